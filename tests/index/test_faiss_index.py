"""CadIndex: FAISS-like search, filters and exclusions, exact under very selective filters."""

import numpy as np
import pytest

from index.faiss_index import INDEX_TYPES, CadIndex, CadRecord


def _records(n: int, synsets=("03001627", "04379243", "02871439")) -> list[CadRecord]:
    return [
        CadRecord(f"{synsets[i % len(synsets)]}/m{i:05d}", synsets[i % len(synsets)], f"m{i:05d}",
                  "x", f"{i}.obj", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
        for i in range(n)
    ]


def _data(n: int, dim: int = 16, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, dim)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _naive(emb, q, k, mask):
    sims = q @ emb.T
    sims[:, ~mask] = -np.inf
    order = np.argsort(-sims, axis=1, kind="stable")[:, :k]
    return order


@pytest.mark.parametrize("index_type", INDEX_TYPES)
def test_self_first_and_cosine(index_type):
    emb = _data(600)
    idx = CadIndex(emb, _records(600), index_type)
    scores, rows = idx.search(emb[:50], 5)
    assert scores.shape == rows.shape == (50, 5)
    assert np.array_equal(rows[:, 0], np.arange(50))
    assert np.allclose(scores[:, 0], 1.0, atol=1e-5)
    assert np.all(np.diff(scores, axis=1) <= 1e-6)


_BUILT: dict = {}


def _built(n: int, index_type: str, seed: int) -> CadIndex:
    """Builds each large index once per session (HNSW construction is the slow part)."""
    key = (n, index_type, seed)
    if key not in _BUILT:
        _BUILT[key] = CadIndex(_data(n, seed=seed), _records(n), index_type)
    return _BUILT[key]


@pytest.mark.parametrize("index_type", INDEX_TYPES)
@pytest.mark.parametrize("n", [300, 9_000])  # 9,000: > 4,096 rows kept, the FAISS selector path
def test_filters_match_naive(index_type, n):
    idx = _built(n, index_type, 1)
    q = _data(7, seed=2)
    allowed = idx.rows_for_synsets(["03001627", "04379243"])  # 2/3 kept: FAISS selector path at 20k
    excluded = np.arange(0, n, 5)
    mask = np.zeros(n, bool)
    mask[allowed] = True
    mask[excluded] = False
    _, rows = idx.search(q, 10, allowed=allowed, excluded=excluded)
    assert mask[rows].all()
    if index_type == "flat":
        assert np.array_equal(rows, _naive(idx.embeddings, q, 10, mask))
    else:  # approximate: still mostly the same set
        ref = _naive(idx.embeddings, q, 10, mask)
        overlap = np.mean([len(set(a) & set(b)) / 10 for a, b in zip(rows, ref, strict=True)])
        assert overlap >= 0.7


@pytest.mark.parametrize("index_type", INDEX_TYPES)
def test_very_selective_filter_is_exact_and_padded(index_type):
    idx = _built(9_000, index_type, 1)
    q = _data(3, seed=4)
    allowed = np.array([17, 4242, 8_999])
    scores, rows = idx.search(q, 5, allowed=allowed)
    assert set(rows[:, :3].ravel()) <= set(allowed.tolist())
    assert np.all(rows[:, 3:] == -1) and np.all(np.isneginf(scores[:, 3:]))
    expected = _naive(idx.embeddings, q, 3, np.isin(np.arange(9_000), allowed))
    assert np.array_equal(rows[:, :3], expected)


def test_everything_excluded_gives_no_rows():
    emb = _data(10)
    idx = CadIndex(emb, _records(10))
    scores, rows = idx.search(emb[:2], 3, excluded=np.arange(10))
    assert np.all(rows == -1) and np.all(np.isneginf(scores))


def test_id_map_and_bad_input():
    emb = _data(9)
    recs = _records(9)
    idx = CadIndex(emb, recs)
    assert idx.row_of(recs[4].cad_id) == 4
    assert list(idx.rows_for_ids([recs[2].cad_id, "nope/x"])) == [2]
    assert idx.categories() == {"02871439": 3, "03001627": 3, "04379243": 3}
    with pytest.raises(ValueError, match="k"):
        idx.search(emb[:1], 0)
    with pytest.raises(ValueError, match="queries"):
        idx.search(np.full((1, 16), np.nan, np.float32), 1)
    with pytest.raises(ValueError, match="columns"):
        idx.search(np.ones((1, 8), np.float32), 1)
    with pytest.raises(ValueError, match="twice"):
        CadIndex(emb[:2], [recs[0], recs[0]])
    with pytest.raises(ValueError, match="index_type"):
        CadIndex(emb, recs, "lsh")


def test_faiss_bytes_roundtrip():
    emb = _data(50)
    idx = CadIndex(emb, _records(50), "hnsw")
    again = CadIndex(emb, _records(50), "hnsw", faiss_index=CadIndex.faiss_from_bytes(idx.faiss_bytes()))
    assert np.array_equal(idx.search(emb[:5], 3)[1], again.search(emb[:5], 3)[1])
    with pytest.raises(ValueError, match="FAISS"):
        CadIndex.faiss_from_bytes(b"garbage" * 10)


def test_auto_index_type_by_size():
    from index.faiss_index import AUTO_FLAT_MAX, resolve_index_type

    assert resolve_index_type("auto", 3049) == "flat"
    assert resolve_index_type("auto", AUTO_FLAT_MAX) == "flat"
    assert resolve_index_type("auto", AUTO_FLAT_MAX + 1) == "hnsw"
    assert resolve_index_type("ivf", 10) == "ivf"
    with pytest.raises(ValueError, match="index_type"):
        resolve_index_type("lsh", 10)


def test_unit_rows_are_kept_not_copied_and_others_normalised():
    emb = _data(50)  # unit rows
    idx = CadIndex(emb, _records(50))
    assert np.shares_memory(idx.embeddings, emb)
    scaled = CadIndex(3.0 * emb, _records(50))
    np.testing.assert_allclose(scaled.embeddings, emb, atol=1e-6)
    with pytest.raises(ValueError, match="NaN or infinite"):
        CadIndex(np.where(np.arange(16) == 3, np.inf, emb), _records(50))


def test_cuda_device_without_a_faiss_gpu_searches_on_the_cpu():
    from index.faiss_index import faiss_gpus

    emb = _data(40)
    cpu, asked = CadIndex(emb, _records(40)), CadIndex(emb, _records(40), device="cuda")
    if faiss_gpus() == 0:
        assert asked._gpu is None
    np.testing.assert_array_equal(cpu.search(emb[:3], 5)[1], asked.search(emb[:3], 5)[1])


def test_ivf_probes_a_measured_share_of_its_lists():
    from index.faiss_index import ivf_nprobe

    assert ivf_nprobe(906) == 32 and ivf_nprobe(4000) == 62 and ivf_nprobe(10) == 10
    rng = np.random.default_rng(0)
    emb = rng.normal(size=(3000, 16)).astype(np.float32)
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    records = _records(len(emb))
    index = CadIndex(emb, records, "ivf")
    assert index.faiss.nprobe == ivf_nprobe(index.faiss.nlist)
    exact = CadIndex(emb, records, "flat")
    q = emb[:50] + 0.05 * rng.normal(size=(50, 16)).astype(np.float32)
    _, got = index.search(q, 10)
    _, want = exact.search(q, 10)
    recall = np.mean([len(set(g) & set(w)) / 10 for g, w in zip(got, want, strict=True)])
    assert recall >= 0.9  # 32 of the 76 lists of 3,000 vectors: nearly exact


def test_metric_sizes_fill_a_cad_without_one_with_its_categorys_median():
    from dataclasses import replace

    recs = _records(9)  # synsets cycle chair, table, bookshelf
    sized = {0: (0.6, 0.8, 0.0), 3: (0.3, 0.4, 0.0), 6: (1.2, 1.6, 0.0), 1: (1.0, 0.0, 0.0)}  # diagonals 1, .5, 2, 1
    recs = [replace(r, metric_extents=sized.get(i)) for i, r in enumerate(recs)]
    sizes = CadIndex(_data(9), recs).metric_sizes
    assert sizes[[0, 3, 6]] == pytest.approx([1.0, 0.5, 2.0])
    assert sizes[1] == pytest.approx(1.0) and sizes[4] == pytest.approx(1.0) and sizes[7] == pytest.approx(1.0)
    assert np.all(np.isnan(sizes[[2, 5, 8]]))  # no bookshelf has a size: no size term for them
    assert np.all(np.isnan(CadIndex(_data(9), _records(9)).metric_sizes))  # a catalog without sizes
    # the id map keeps the size; rows written before sizes existed read as unknown
    row = recs[0].to_json()
    assert CadRecord.from_json(row) == recs[0] and row["metric_extents"] == [0.6, 0.8, 0.0]
    old = {k: v for k, v in recs[1].to_json().items() if k != "metric_extents"}
    assert CadRecord.from_json(old).metric_extents is None and recs[2].to_json()["metric_extents"] is None
