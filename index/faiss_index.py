"""`CadIndex`: a FAISS inner-product index over CAD embeddings with its id map and filters.

Scores are cosine similarities (embeddings and queries are L2-normalised, so the inner
product is the cosine): higher is better, 1 is identical.

Index types:
- ``"flat"`` (default): ``faiss.IndexFlatIP``, exact.
- ``"hnsw"``: ``faiss.IndexHNSWFlat`` (graph, approximate) for large databases.
- ``"ivf"``: ``faiss.IndexIVFFlat`` with a flat inner-product quantizer (approximate).
- ``"auto"`` (what a build is asked for; never stored): ``resolve_index_type`` picks flat up to
  ``AUTO_FLAT_MAX`` CADs, HNSW above (bench/bench_ann.py, docs/benchmarks/scale.md).

On ``device="cuda"`` with a FAISS built with GPU support, unfiltered searches of a flat or IVF
index run on a GPU copy; the CPU index stays the one persisted and the one filters use.

Filtered search (an ``allowed`` set and/or ``excluded`` rows) is exact whatever the index
type when the filter keeps few rows (brute force over the kept rows, which we hold in memory
anyway); otherwise FAISS searches with an ``IDSelector``, and an approximate index that
returns fewer than ``min(k, kept)`` hits falls back to the exact path, so a very selective
filter never loses results.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import faiss
import numpy as np

from geometry.overlap import popcounts
from geometry.placement import unit_box_matrices

INDEX_TYPES: tuple[str, ...] = ("flat", "hnsw", "ivf")
# what `CADRET_INDEX_TYPE` / `--index-type` accept: a type, or "auto" (`resolve_index_type`)
INDEX_CHOICES: tuple[str, ...] = ("auto", *INDEX_TYPES)

# "auto" keeps exact search up to this many CADs: one exact query stays <= 2 ms there
# (bench/bench_ann.py --flat-sweep; docs/benchmarks/scale.md), then HNSW, the measured winner
AUTO_FLAT_MAX = 25_000
HNSW_M = 32
HNSW_EF_CONSTRUCTION = 80
# efSearch of a query for k results: recall@100 >= 0.95 at 1M (bench/bench_ann.py)
HNSW_EF_SEARCH = 128

# below this share of kept rows a filtered query is answered by exact brute force
_EXACT_SHARE = 0.05
# and always below this many kept rows (a (Q, kept) matrix product is cheaper than FAISS setup)
_EXACT_ROWS = 4096


@dataclass(frozen=True)
class CadRecord:
    """One indexed CAD: its id, category and normalised-mesh box (for the placement).

    ``center`` (3,) and ``extents`` (3,) are the axis-aligned bounding box of the
    normalised mesh (ARCHITECTURE.md, "The one normalisation"); ``mesh_path`` is relative to
    the catalog root; ``metric_extents`` the CAD's real-world size in metres when its catalog
    gives one (``readers.shapenet.read_metric_extents``), else None.
    """

    cad_id: str
    synset: str
    model_id: str
    category: str
    mesh_path: str
    center: tuple[float, float, float]
    extents: tuple[float, float, float]
    metric_extents: tuple[float, float, float] | None = None

    def to_json(self) -> dict:
        """Returns a JSON-ready dict (the id-map row persisted with the index)."""
        return {
            "cad_id": self.cad_id,
            "synset": self.synset,
            "model_id": self.model_id,
            "category": self.category,
            "mesh_path": self.mesh_path,
            "center": [float(v) for v in self.center],
            "extents": [float(v) for v in self.extents],
            "metric_extents": None if self.metric_extents is None else [float(v) for v in self.metric_extents],
        }

    @classmethod
    def from_json(cls, row: dict) -> CadRecord:
        """Returns the record written by `to_json`; ValueError naming the missing field."""
        try:
            return cls(
                cad_id=str(row["cad_id"]),
                synset=str(row["synset"]),
                model_id=str(row["model_id"]),
                category=str(row["category"]),
                mesh_path=str(row["mesh_path"]),
                center=tuple(float(v) for v in row["center"]),  # type: ignore[arg-type]
                extents=tuple(float(v) for v in row["extents"]),  # type: ignore[arg-type]
                metric_extents=None if row.get("metric_extents") is None  # absent in older id maps
                else tuple(float(v) for v in row["metric_extents"]),  # type: ignore[arg-type]
            )
        except KeyError as exc:
            raise ValueError(f"id map row lacks field {exc.args[0]!r}") from None


def metric_sizes(records: Sequence[CadRecord]) -> np.ndarray:
    """Returns (N,) each CAD's real-world box diagonal in metres, what re-ranking compares a
    query box's size with (``index.rerank``). A CAD without a size takes its category's median
    over the CADs that have one (a ShapeNet model among sized procedural ones is judged as a
    typical member of its class); NaN where no CAD of its category has a size (no size term)."""
    sizes = np.array([np.nan if r.metric_extents is None else float(np.linalg.norm(r.metric_extents))
                      for r in records], dtype=np.float64)
    missing = np.isnan(sizes)
    if missing.any() and not missing.all():
        synsets = np.array([r.synset for r in records])
        for synset in np.unique(synsets[missing]):
            same = synsets == synset
            known = sizes[same & ~missing]
            if known.size:
                sizes[same & missing] = np.median(known)
    return sizes


def resolve_index_type(index_type: str, count: int) -> str:
    """Returns the FAISS index type to build for ``count`` CADs ("auto": by size)."""
    if index_type == "auto":
        return "flat" if count <= AUTO_FLAT_MAX else "hnsw"
    if index_type not in INDEX_TYPES:
        raise ValueError(f"`index_type` must be one of {INDEX_CHOICES}, got {index_type!r}")
    return index_type


def faiss_gpus() -> int:
    """Returns the GPUs FAISS can use (0 with faiss-cpu, which has no GPU code)."""
    if not hasattr(faiss, "StandardGpuResources"):
        return 0
    return int(faiss.get_num_gpus())


def _normalise_rows(x: np.ndarray, name: str) -> np.ndarray:
    """Returns float32 C-contiguous rows of unit norm; ValueError for NaN/inf or zero rows.

    Rows already of unit norm are returned as they are, not copied: a memory-mapped store
    array stays mapped (shared by the processes that map it).
    """
    x = np.ascontiguousarray(x, dtype=np.float32)
    if x.ndim != 2:
        raise ValueError(f"`{name}` must have shape (N, E), got {x.shape}")
    # einsum: the squared norms without an (N, E) temporary
    sq = np.einsum("ij,ij->i", x, x, dtype=np.float64)  # (N,)
    if not np.all(np.isfinite(sq)):
        raise ValueError(f"`{name}` contains NaN or infinite values")
    if x.shape[0] and float(sq.min()) <= 1e-24:
        raise ValueError(f"`{name}` contains a zero vector")
    if x.shape[0] == 0 or float(np.abs(sq - 1.0).max()) <= 1e-5:
        return x
    norms = np.sqrt(sq)[:, None]  # (N, 1)
    return np.ascontiguousarray(x / np.maximum(norms, 1e-12), dtype=np.float32)


def ivf_nprobe(nlist: int) -> int:
    """Returns the lists an IVF search probes: 1/64 of them, at least 32, which keeps recall@100
    above 0.999 from 51,300 to 1M vectors well within the latency budget (bench/bench_ann.py,
    docs/benchmarks/scale.md)."""
    return min(nlist, max(32, nlist // 64))


def _make_faiss(
    embeddings: np.ndarray, index_type: str, hnsw_m: int, ivf_nlist: int | None
) -> faiss.Index:
    """Returns a trained FAISS index holding ``embeddings`` (N, E) at rows 0..N-1."""
    n, dim = embeddings.shape
    if index_type == "flat":
        index = faiss.IndexFlatIP(dim)
    elif index_type == "hnsw":
        index = faiss.IndexHNSWFlat(dim, hnsw_m, faiss.METRIC_INNER_PRODUCT)
        index.hnsw.efConstruction = HNSW_EF_CONSTRUCTION
        index.hnsw.efSearch = HNSW_EF_SEARCH
    elif index_type == "ivf":
        # FAISS wants >= 39 training points per list; a tiny database gets one list
        nlist = ivf_nlist or max(1, min(int(4 * np.sqrt(max(n, 1))), n // 39))
        quantizer = faiss.IndexFlatIP(dim)
        index = faiss.IndexIVFFlat(quantizer, dim, nlist, faiss.METRIC_INNER_PRODUCT)
        index.cp.seed = 0
        index.train(embeddings)
        index.nprobe = ivf_nprobe(nlist)
        # the quantizer must outlive this frame: FAISS holds a raw pointer to it
        index.own_fields = True
        quantizer.this.disown()
    else:
        raise ValueError(f"`index_type` must be one of {INDEX_TYPES}, got {index_type!r}")
    if n:
        index.add(embeddings)
    return index


class CadIndex:
    """An inner-product FAISS index over CAD embeddings, with the id map and metadata.

    Args:
        embeddings: (N, E) float32 CAD embeddings, row i belongs to ``records[i]``;
            normalised here so that scores are cosines.
        records: N ``CadRecord``, unique ``cad_id``.
        index_type: "flat" (exact, default), "hnsw" or "ivf".
        faiss_index: an already built FAISS index over the same rows (loading from disk).
        grids: (N, R^3 / 8) uint8, each CAD's surface shell (``geometry.overlap.surface_shell``
            of its solid grid) bit-packed, row-aligned: what re-ranking compares queries with;
            None: no re-ranking. Kept as given when already uint8 and C-contiguous (a
            memory-mapped store file stays mapped).
        device: "cpu", or "cuda": unfiltered searches of a flat or IVF index on a GPU copy
            when FAISS has GPU support (``faiss_gpus``), else on the CPU.
    """

    def __init__(
        self,
        embeddings: np.ndarray,
        records: Sequence[CadRecord],
        index_type: str = "flat",
        *,
        hnsw_m: int = HNSW_M,
        ivf_nlist: int | None = None,
        faiss_index: faiss.Index | None = None,
        grids: np.ndarray | None = None,
        device: str = "cpu",
    ) -> None:
        if index_type not in INDEX_TYPES:
            raise ValueError(f"`index_type` must be one of {INDEX_TYPES}, got {index_type!r}")
        self.embeddings = _normalise_rows(embeddings, "embeddings")  # (N, E)
        if len(records) != self.embeddings.shape[0]:
            raise ValueError(
                f"`records` has {len(records)} rows but `embeddings` has {self.embeddings.shape[0]}"
            )
        self.records: tuple[CadRecord, ...] = tuple(records)
        self._row_of: dict[str, int] = {}
        for row, record in enumerate(self.records):
            if record.cad_id in self._row_of:
                raise ValueError(f"`records` holds cad_id {record.cad_id!r} twice")
            self._row_of[record.cad_id] = row
        self._synsets = np.array([r.synset for r in self.records], dtype=object)
        # (N, 4, 4): each CAD's normalised-mesh box onto the unit box, row-aligned; a match's
        # placement is its query's box matrix @ this
        extents = np.array([r.extents for r in self.records], dtype=np.float64).reshape(-1, 3)
        self.unit_boxes = unit_box_matrices(
            np.array([r.center for r in self.records], dtype=np.float64).reshape(-1, 3), extents
        )
        # (N, 3) unit-norm box proportions, as a query's scale vector
        self.scales = extents / np.maximum(np.linalg.norm(extents, axis=1, keepdims=True), 1e-12)
        self.metric_sizes = metric_sizes(self.records)
        self.grids: np.ndarray | None = None
        self.grid_counts: np.ndarray | None = None  # (N,) occupied voxels of each grid
        if grids is not None:
            grids = np.ascontiguousarray(grids, dtype=np.uint8)  # no copy when it already is
            if grids.ndim != 2 or grids.shape[0] != len(self.records):
                raise ValueError(f"`grids` must have shape ({len(self.records)}, R^3 / 8), got {grids.shape}")
            self.grids = grids
            self.grid_counts = popcounts(grids)
        self.index_type = index_type
        if faiss_index is None:
            faiss_index = _make_faiss(self.embeddings, index_type, hnsw_m, ivf_nlist)
        elif faiss_index.ntotal != len(self.records) or faiss_index.d != self.dimension:
            raise ValueError(
                f"`faiss_index` holds {faiss_index.ntotal} x {faiss_index.d} vectors, expected "
                f"{len(self.records)} x {self.dimension}"
            )
        self.faiss = faiss_index
        self._gpu: faiss.Index | None = None
        if device == "cuda" and index_type in ("flat", "ivf") and faiss_gpus() > 0:
            self._gpu_resources = faiss.StandardGpuResources()  # must outlive the GPU index
            self._gpu = faiss.index_cpu_to_gpu(self._gpu_resources, 0, faiss_index)

    # ----------------------------------------------------------------- id map
    @property
    def size(self) -> int:
        """Returns the number of indexed CADs."""
        return len(self.records)

    @property
    def dimension(self) -> int:
        """Returns the embedding dimension E."""
        return int(self.embeddings.shape[1])

    @property
    def ids(self) -> list[str]:
        """Returns the CAD ids in row order."""
        return [r.cad_id for r in self.records]

    def row_of(self, cad_id: str) -> int:
        """Returns the row of ``cad_id``; KeyError when it is not indexed."""
        return self._row_of[cad_id]

    def record(self, cad_id: str) -> CadRecord:
        """Returns the record of ``cad_id``; KeyError when it is not indexed."""
        return self.records[self._row_of[cad_id]]

    def categories(self) -> dict[str, int]:
        """Returns {synset: number of CADs}, sorted by synset."""
        out: dict[str, int] = {}
        for r in self.records:
            out[r.synset] = out.get(r.synset, 0) + 1
        return dict(sorted(out.items()))

    def rows_for_synsets(self, synsets: Iterable[str]) -> np.ndarray:
        """Returns the sorted rows (M,) int64 whose synset is in ``synsets``."""
        wanted = set(synsets)
        mask = np.fromiter((s in wanted for s in self._synsets), dtype=bool, count=self.size)
        return np.flatnonzero(mask).astype(np.int64)

    def rows_for_ids(self, cad_ids: Iterable[str]) -> np.ndarray:
        """Returns the sorted rows (M,) int64 of the indexed ids among ``cad_ids`` (others skipped)."""
        rows = {self._row_of[c] for c in cad_ids if c in self._row_of}
        return np.array(sorted(rows), dtype=np.int64)

    # ----------------------------------------------------------------- search
    def search(
        self,
        queries: np.ndarray,
        k: int,
        allowed: np.ndarray | Sequence[int] | None = None,
        excluded: np.ndarray | Sequence[int] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Returns the k best rows per query, FAISS style.

        Args:
            queries: (Q, E) float32 query embeddings (normalised here).
            k: number of results per query, >= 1.
            allowed: rows that may be returned (None: all).
            excluded: rows that must not be returned (None: none).

        Returns:
            scores (Q, k) float32 cosine similarities, descending per row, and rows (Q, k)
            int64; where fewer than k rows pass the filters the tail holds row -1 and score
            -inf.
        """
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise ValueError(f"`k` must be an integer >= 1, got {k!r}")
        q = _normalise_rows(queries, "queries")  # (Q, E)
        if q.shape[1] != self.dimension:
            raise ValueError(f"`queries` must have {self.dimension} columns, got {q.shape[1]}")
        n_q = q.shape[0]
        scores = np.full((n_q, k), -np.inf, dtype=np.float32)
        rows = np.full((n_q, k), -1, dtype=np.int64)
        if n_q == 0 or self.size == 0:
            return scores, rows

        mask = None
        if allowed is not None or excluded is not None:
            mask = np.ones(self.size, dtype=bool)
            if allowed is not None:
                mask[:] = False
                mask[self._valid_rows(allowed, "allowed")] = True
            if excluded is not None:
                mask[self._valid_rows(excluded, "excluded")] = False
        kept = self.size if mask is None else int(mask.sum())
        if kept == 0:
            return scores, rows
        k_eff = min(k, kept)

        if mask is not None and (kept <= _EXACT_ROWS or kept < _EXACT_SHARE * self.size):
            s, r = self._exact_subset(q, k_eff, np.flatnonzero(mask))
        else:
            s, r = self._faiss_search(q, k_eff, mask)
            if self.index_type != "flat" and bool((r < 0).any()):
                # an approximate index can come back short under a filter: redo exactly
                kept_rows = np.flatnonzero(mask) if mask is not None else np.arange(self.size)
                s, r = self._exact_subset(q, k_eff, kept_rows)
        scores[:, :k_eff] = s
        rows[:, :k_eff] = r
        return scores, rows

    def _valid_rows(self, rows: np.ndarray | Sequence[int], name: str) -> np.ndarray:
        """Returns ``rows`` as int64; ValueError when a row is outside [0, N)."""
        r = np.asarray(rows, dtype=np.int64).reshape(-1)
        if r.size and (int(r.min()) < 0 or int(r.max()) >= self.size):
            raise ValueError(f"`{name}` holds a row outside [0, {self.size})")
        return r

    def _exact_subset(
        self, q: np.ndarray, k: int, kept_rows: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Returns exact top-k over ``kept_rows`` (M,), as (Q, k) scores and rows."""
        sims = q @ self.embeddings[kept_rows].T  # (Q, M)
        if k < sims.shape[1]:
            part = np.argpartition(-sims, k - 1, axis=1)[:, :k]  # (Q, k) unordered
        else:
            part = np.broadcast_to(np.arange(sims.shape[1]), (sims.shape[0], sims.shape[1]))
        part_scores = np.take_along_axis(sims, part, axis=1)
        # descending score, ties broken by the lower row (FAISS flat does the same)
        order = np.lexsort((kept_rows[part], -part_scores), axis=1)
        top = np.take_along_axis(part, order, axis=1)
        return np.take_along_axis(sims, top, axis=1).astype(np.float32), kept_rows[top]

    def _faiss_search(
        self, q: np.ndarray, k: int, mask: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Returns FAISS top-k, restricted to ``mask`` (N,) bool when given."""
        if mask is None and self._gpu is not None:
            s, r = self._gpu.search(q, k)
            return s.astype(np.float32), r.astype(np.int64)
        params = None
        selector = None
        if mask is not None:
            bits = np.packbits(mask, bitorder="little")
            selector = faiss.IDSelectorBitmap(self.size, faiss.swig_ptr(bits))
        if self.index_type == "hnsw":
            params = faiss.SearchParametersHNSW()
            params.efSearch = max(HNSW_EF_SEARCH, k)
        elif self.index_type == "ivf":
            params = faiss.SearchParametersIVF()
            params.nprobe = self.faiss.nprobe
        elif selector is not None:
            params = faiss.SearchParameters()
        if params is not None and selector is not None:
            params.sel = selector
        # `bits` and `selector` stay referenced by this frame while FAISS reads them
        s, r = self.faiss.search(q, k, params=params)
        return s.astype(np.float32), r.astype(np.int64)

    # ----------------------------------------------------------------- bytes
    def faiss_bytes(self) -> bytes:
        """Returns the FAISS index serialised (``faiss.serialize_index``)."""
        return faiss.serialize_index(self.faiss).tobytes()

    @staticmethod
    def faiss_from_file(path) -> faiss.Index:
        """Returns the FAISS index of a file written from `faiss_bytes`, its vectors memory-mapped
        (``IO_FLAG_MMAP_IFC``: the pages are the file's, shared by every process mapping it);
        ValueError when it does not parse."""
        try:
            return faiss.read_index(str(path), faiss.IO_FLAG_MMAP_IFC)
        except RuntimeError as exc:
            raise ValueError(f"not a FAISS index: {exc}") from None

    @staticmethod
    def faiss_from_bytes(data: bytes) -> faiss.Index:
        """Returns the FAISS index stored by `faiss_bytes`; ValueError when it does not parse."""
        try:
            return faiss.deserialize_index(np.frombuffer(data, dtype=np.uint8))
        except RuntimeError as exc:
            raise ValueError(f"not a FAISS index: {exc}") from None


def set_faiss_threads(threads: int) -> None:
    """Sets FAISS's OpenMP thread count (``threads`` >= 1)."""
    if threads < 1:
        raise ValueError(f"`threads` must be >= 1, got {threads}")
    faiss.omp_set_num_threads(int(threads))
