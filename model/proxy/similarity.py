"""The proxy similarity P = w_p F_percep + w_g F_geo for all scan x CAD pairs, cached on disk.

P is the training signal of the weakly-supervised loss (METHOD.md 5.1): it needs no
scan-CAD association, only the scans' crops (occupancy, observed-space mask, scale) and the
CADs' voxels. Computation runs in chunks of scans (matrix products); per-object perceptual
features and the P matrix are cached under a folder, each as ``<name>.npy``/``.npz`` plus a
``<name>.json`` manifest holding the content hashes of the inputs, the settings and the file's
own sha256, so a changed input or setting recomputes and a damaged file is never served.
"""

from __future__ import annotations

import hashlib
import io
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from model.proxy.geometric import geometric_similarity
from model.proxy.perceptual import Describer, PerceptualConfig, perceptual_similarity
from model.proxy.render import RenderConfig, render_views

CACHE_FORMAT = 1


@dataclass(frozen=True)
class ProxyConfig:
    """Settings of the proxy similarity.

    Attributes:
        weight_percep: weight of F_percep (paper 0.7); ignored when the descriptor is "none".
        weight_geo: weight of F_geo (paper 0.3); 1.0 is used alone when there is no F_percep.
        perceptual: the image descriptor (docs/PROXY.md: the default is measured).
        render: renderer settings (image size 128, the paper's 5 views).
        scale_tau: None, or the width of the scale-vector agreement multiplied into F_geo.
        chunk: scans per matrix-product chunk.
    """

    weight_percep: float = 0.7
    weight_geo: float = 0.3
    perceptual: PerceptualConfig = field(default_factory=PerceptualConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    scale_tau: float | None = None
    chunk: int = 512

    def __post_init__(self) -> None:
        for name in ("weight_percep", "weight_geo"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"`{name}` must be finite and >= 0, got {value}")
        if self.scale_tau is not None and not self.scale_tau > 0:
            raise ValueError(f"`scale_tau` must be None or > 0, got {self.scale_tau}")
        if self.chunk < 1:
            raise ValueError(f"`chunk` must be >= 1, got {self.chunk}")

    def feature_key(self) -> dict:
        """Returns the settings the per-object perceptual features depend on."""
        return {"perceptual": self.perceptual.key(), "render": asdict(self.render)}

    def key(self) -> dict:
        """Returns every setting P depends on."""
        return {
            **self.feature_key(),
            "weight_percep": self.weight_percep,
            "weight_geo": self.weight_geo,
            "scale_tau": self.scale_tau,
        }


@dataclass(frozen=True, eq=False)
class ProxyObjects:
    """Objects entering the proxy: scan crops (with mask) or CADs (mask None).

    occupancy: (N, R, R, R) bool; mask: (N, R, R, R) bool observed space or None;
    scale: (N, 3) float32 unit-norm scale vectors.
    """

    occupancy: np.ndarray
    scale: np.ndarray
    mask: np.ndarray | None = None

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupancy)
        if occ.ndim != 4 or occ.dtype != np.bool_ or len(set(occ.shape[1:])) != 1:
            raise ValueError(f"`occupancy` must be bool (N, R, R, R), got {occ.dtype} {occ.shape}")
        scale = np.asarray(self.scale, dtype=np.float32)
        if scale.shape != (occ.shape[0], 3) or not np.all(np.isfinite(scale)):
            raise ValueError(f"`scale` must be finite with shape {(occ.shape[0], 3)}, got {scale.shape}")
        if self.mask is not None:
            mask = np.asarray(self.mask)
            if mask.shape != occ.shape or mask.dtype != np.bool_:
                raise ValueError(f"`mask` must be bool {occ.shape}, got {mask.dtype} {mask.shape}")
            object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "occupancy", occ)
        object.__setattr__(self, "scale", scale)

    def __len__(self) -> int:
        return int(self.occupancy.shape[0])

    def content_hash(self) -> str:
        """Returns the sha256 of the objects' grids, masks and scales."""
        h = hashlib.sha256()
        h.update(str(self.occupancy.shape).encode())
        h.update(np.packbits(self.occupancy.reshape(-1)).tobytes())
        h.update(np.ascontiguousarray(self.scale, dtype="<f4").tobytes())
        if self.mask is not None:
            h.update(b"mask")
            h.update(np.packbits(self.mask.reshape(-1)).tobytes())
        return h.hexdigest()

    def subset(self, index: np.ndarray) -> ProxyObjects:
        """Returns the objects at ``index`` (int array)."""
        return ProxyObjects(
            self.occupancy[index], self.scale[index], None if self.mask is None else self.mask[index]
        )


@dataclass(frozen=True, eq=False)
class ObjectFeatures:
    """Per-object perceptual features: desc (N, V, D) float16 unit per view, coverage (N, V) float32."""

    desc: np.ndarray
    coverage: np.ndarray


def compute_features(
    objects: ProxyObjects,
    config: ProxyConfig = ProxyConfig(),
    describer: Describer | None = None,
    progress: bool = False,
    batch: int = 32,
) -> ObjectFeatures:
    """Returns the rendered-view descriptors and per-view pixel coverage of every object."""
    describer = describer or Describer(config.perceptual)
    n, v = len(objects), len(config.render.views)
    pixels = float(config.render.image_size**2)
    coverage = np.zeros((n, v), dtype=np.float32)
    if not describer.enabled:
        return ObjectFeatures(np.zeros((n, v, 0), dtype=np.float16), coverage)
    chunks = []
    starts = range(0, n, batch)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="proxy features", unit="batch", total=len(starts))
    for start in starts:
        stop = min(start + batch, n)
        comps = []
        for i in range(start, stop):
            comp, cov = render_views(objects.occupancy[i], objects.scale[i], config.render)
            comps.append(comp)
            coverage[i] = cov.reshape(v, -1).sum(axis=1) / pixels
        chunks.append(describer(np.stack(comps)).astype(np.float16))
    desc = np.concatenate(chunks) if chunks else np.zeros((0, v, 0), dtype=np.float16)
    return ObjectFeatures(desc, coverage)


SOURCES = ("combined", "geometric", "perceptual")


def proxy_components(
    scans: ProxyObjects,
    scan_features: ObjectFeatures,
    cads: ProxyObjects,
    cad_features: ObjectFeatures,
    config: ProxyConfig = ProxyConfig(),
    chunk: int | None = None,
) -> dict[str, np.ndarray]:
    """Returns F_geo and F_percep, each (S, C) float32, of every scan with every CAD.

    Args:
        scans: S scan crops, with their observed-space masks.
        scan_features: their perceptual features (``compute_features``).
        cads: C CADs (no mask).
        cad_features: their perceptual features.
        config: the F_geo option and chunk size.
        chunk: scans per chunk (default ``config.chunk``); the result does not depend on it.

    ``"perceptual"`` is all zeros for the geometry-only descriptor ("none").
    """
    if scans.mask is None:
        raise ValueError("`scans.mask` is required: F_geo counts only the scan's observed space")
    chunk = chunk or config.chunk
    has_percep = scan_features.desc.shape[-1] > 0
    cad_desc = cad_features.desc.astype(np.float32)
    geo = np.empty((len(scans), len(cads)), dtype=np.float32)
    percep = np.zeros((len(scans), len(cads)), dtype=np.float32)
    for start in range(0, len(scans), chunk):
        sl = slice(start, min(start + chunk, len(scans)))
        geo[sl] = geometric_similarity(
            scans.occupancy[sl], scans.mask[sl], scans.scale[sl],
            cads.occupancy, cads.scale, config.scale_tau, chunk,
        )  # (s, C)
        if has_percep:
            percep[sl] = perceptual_similarity(
                scan_features.desc[sl].astype(np.float32), scan_features.coverage[sl], cad_desc
            )  # (s, C)
    return {"geometric": geo, "perceptual": percep}


def combine(
    components: dict[str, np.ndarray], config: ProxyConfig = ProxyConfig(), source: str = "combined"
) -> np.ndarray:
    """Returns P from its components: ``w_p F_percep + w_g F_geo`` ("combined") or one of them.

    With the geometry-only descriptor ("none") "combined" is F_geo alone.
    """
    if source not in SOURCES:
        raise ValueError(f"`source` must be one of {SOURCES}, got {source!r}")
    if source != "combined":
        return components[source]
    if config.perceptual.descriptor == "none" or config.weight_percep == 0:
        return components["geometric"]
    return config.weight_percep * components["perceptual"] + config.weight_geo * components["geometric"]


def with_real_size(p: np.ndarray, scan_sizes: np.ndarray, cad_sizes: np.ndarray, tau: float) -> np.ndarray:
    """Returns the (S, C) proxy times the real-size agreement of each scan's box diagonal with
    each CAD's (metres; ``geometry.overlap.size_agreement``, the re-rank's term): the teacher
    told what the service's re-ranker knows. A scan or CAD without a size keeps its row or column."""
    from geometry.overlap import size_agreement

    out = np.array(p, dtype=np.float32, copy=True)
    for i, size in enumerate(np.asarray(scan_sizes, np.float64)):
        if np.isfinite(size) and size > 0:
            out[i] *= size_agreement(float(size), cad_sizes, tau).astype(np.float32)
    return out


def proxy_matrix(
    scans: ProxyObjects,
    scan_features: ObjectFeatures,
    cads: ProxyObjects,
    cad_features: ObjectFeatures,
    config: ProxyConfig = ProxyConfig(),
    chunk: int | None = None,
) -> np.ndarray:
    """Returns the (S, C) float32 proxy similarity P (see ``proxy_components``)."""
    return combine(proxy_components(scans, scan_features, cads, cad_features, config, chunk), config)


# ----------------------------------------------------------------------------- cache


def _digest(payload: dict) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:24]


class ProxyCache:
    """A folder of cached features and P matrices; every entry has a JSON manifest.

    ``hits`` / ``misses`` count lookups (for tests and logs).
    """

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.hits = 0
        self.misses = 0

    def _load(self, name: str, key: dict) -> bytes | None:
        manifest_path = self.root / f"{name}.json"
        try:
            manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
            blob = (self.root / manifest["file"]).read_bytes()
        except (OSError, ValueError, KeyError):
            self.misses += 1
            return None
        # compare in JSON form: tuples of the settings come back from JSON as lists
        if manifest.get("key") != json.loads(json.dumps(key)) or hashlib.sha256(blob).hexdigest() != manifest.get("sha256"):
            self.misses += 1
            return None
        self.hits += 1
        return blob

    def _store(self, name: str, suffix: str, key: dict, blob: bytes, extra: dict) -> None:
        from cadret.atomic import write_bytes_atomic, write_text_atomic

        file = f"{name}{suffix}"
        write_bytes_atomic(self.root / file, blob)
        manifest = {
            "format": CACHE_FORMAT,
            "file": file,
            "sha256": hashlib.sha256(blob).hexdigest(),
            "key": key,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
            **extra,
        }
        # the manifest goes last: a crash in between leaves an entry that fails its checksum
        write_text_atomic(self.root / f"{name}.json", json.dumps(manifest, indent=1, sort_keys=True))

    def features(
        self, objects: ProxyObjects, config: ProxyConfig, role: str, progress: bool = False
    ) -> ObjectFeatures:
        """Returns the objects' features, from the cache when inputs and settings match."""
        key = {"format": CACHE_FORMAT, "objects": objects.content_hash(), **config.feature_key()}
        name = f"features-{role}-{_digest(key)}"
        blob = self._load(name, key)
        if blob is not None:
            with np.load(io.BytesIO(blob), allow_pickle=False) as z:
                return ObjectFeatures(z["desc"], z["coverage"])
        feats = compute_features(objects, config, progress=progress)
        buf = io.BytesIO()
        np.savez(buf, desc=feats.desc, coverage=feats.coverage)
        self._store(name, ".npz", key, buf.getvalue(), {"count": len(objects), "role": role})
        return feats

    def components(
        self,
        scans: ProxyObjects,
        cads: ProxyObjects,
        config: ProxyConfig = ProxyConfig(),
        name: str = "P",
        progress: bool = False,
    ) -> dict[str, np.ndarray]:
        """Returns F_geo and F_percep (S, C), computing (and caching) features and both on a miss."""
        key = {
            "format": CACHE_FORMAT,
            "scans": scans.content_hash(),
            "cads": cads.content_hash(),
            **config.feature_key(),
            "scale_tau": config.scale_tau,
        }
        name = f"{name}-{_digest(key)}"  # several scan sets can share one cache folder
        out = {}
        for part in ("geometric", "perceptual"):
            blob = self._load(f"{name}-{part}", key)
            if blob is None:
                break
            out[part] = np.load(io.BytesIO(blob), allow_pickle=False)
        if len(out) == 2:
            return out
        scan_feats = self.features(scans, config, "scans", progress)
        cad_feats = self.features(cads, config, "cads", progress)
        out = proxy_components(scans, scan_feats, cads, cad_feats, config)
        for part, mat in out.items():
            buf = io.BytesIO()
            np.save(buf, mat)
            self._store(f"{name}-{part}", ".npy", key, buf.getvalue(), {"shape": list(mat.shape)})
        return out

    def matrix(
        self,
        scans: ProxyObjects,
        cads: ProxyObjects,
        config: ProxyConfig = ProxyConfig(),
        name: str = "P",
        progress: bool = False,
    ) -> np.ndarray:
        """Returns the (S, C) proxy matrix P (from cached components when inputs match)."""
        return combine(self.components(scans, cads, config, name, progress), config)
