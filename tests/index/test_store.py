"""IndexStore: versioned atomic persistence, checksums, mismatch and corruption detection."""

import json
import shutil
import time

import numpy as np
import pytest

from index.faiss_index import CadIndex, CadRecord
from index.store import FILES, IndexCorruptError, IndexMismatchError, IndexStore


def _index(n=20, seed=0, index_type="flat"):
    rng = np.random.default_rng(seed)
    emb = rng.normal(size=(n, 8)).astype(np.float32)
    recs = [CadRecord(f"s/m{i}", "s", f"m{i}", "chair", f"s/m{i}/model.obj", (0.1, 0.2, 0.3), (1.0, 0.5, 0.25))
            for i in range(n)]
    grids = rng.integers(0, 256, size=(n, 32**3 // 8), dtype=np.uint8)
    return CadIndex(emb, recs, index_type, grids=grids)


def _save(store, idx, cat="cat", ck="ck"):
    return store.save(idx, checkpoint_hash=ck, checkpoint_trained=False, catalog_hash=cat,
                      catalog_root="/x", resolution=32, padding=2)


def test_roundtrip(tmp_path):
    store = IndexStore(tmp_path)
    idx = _index(index_type="ivf")
    saved = _save(store, idx)
    assert store.current_version() == saved.manifest.version
    loaded = store.load(expected_checkpoint_hash="ck", expected_catalog_hash="cat")
    assert loaded.index.ids == idx.ids
    assert loaded.index.records[3] == idx.records[3]
    assert loaded.manifest.count == 20 and loaded.manifest.dimension == 8
    assert loaded.manifest.index_type == "ivf"
    q = idx.embeddings[:4]
    assert np.array_equal(loaded.index.search(q, 3)[1], idx.search(q, 3)[1])
    assert set(loaded.manifest.files) == set(FILES)
    np.testing.assert_array_equal(loaded.index.grids, idx.grids)


def test_mismatch_names_field(tmp_path):
    store = IndexStore(tmp_path)
    _save(store, _index())
    with pytest.raises(IndexMismatchError) as err:
        store.load(expected_checkpoint_hash="other")
    assert err.value.field == "checkpoint_hash"
    with pytest.raises(IndexMismatchError, match="catalog_hash"):
        store.load(expected_catalog_hash="other")
    with pytest.raises(IndexMismatchError, match="index_type"):
        store.load(expected_index_type="hnsw")


@pytest.mark.parametrize("name", FILES)
def test_flipped_bytes_detected_naming_file(tmp_path, name):
    store = IndexStore(tmp_path)
    saved = _save(store, _index())
    path = saved.path / name
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(IndexCorruptError) as err:
        store.load()
    assert err.value.path == str(path)


def test_missing_and_unparsable_files(tmp_path):
    store = IndexStore(tmp_path)
    with pytest.raises(FileNotFoundError):
        store.load()
    saved = _save(store, _index())
    (saved.path / "index.faiss").unlink()
    with pytest.raises(IndexCorruptError, match="index.faiss"):
        store.load()
    saved = _save(store, _index())
    (saved.path / "manifest.json").write_text("{not json")
    with pytest.raises(IndexCorruptError, match="manifest.json"):
        store.load()


def test_versions_pruned_and_current_swapped(tmp_path):
    store = IndexStore(tmp_path, keep=2)
    versions = [_save(store, _index(seed=s)).manifest.version for s in range(4)]
    assert store.current_version() == versions[-1]
    assert store.list_versions() == versions[-2:]
    assert not list((tmp_path / "versions").glob(".tmp-*"))
    kept = store.save(_index(seed=9), checkpoint_hash="ck", checkpoint_trained=True, catalog_hash="cat",
                      catalog_root="/x", resolution=32, padding=2, make_current=False)
    assert store.current_version() == versions[-1]
    store.set_current(kept.manifest.version)
    assert store.load().manifest.checkpoint_trained is True
    manifest = json.loads((kept.path / "manifest.json").read_text())
    assert manifest["files"]["index.faiss"]["sha256"]


def test_loaded_arrays_are_mapped_from_the_version_files(tmp_path):
    """Embeddings, grids and the FAISS vectors are memory-mapped from the store (shared by the
    processes serving one version), not read into private memory."""
    from pathlib import Path

    maps = Path("/proc/self/maps")
    if not maps.is_file():
        pytest.skip("no /proc/self/maps (not Linux)")
    store = IndexStore(tmp_path)
    idx = _index(n=64)
    saved = _save(store, idx)
    loaded = store.load()
    folder = saved.path
    mapped = {line.split()[-1] for line in maps.read_text().splitlines() if str(folder) in line}
    assert {str(folder / n) for n in ("embeddings.npy", "grids.npy", "index.faiss")} <= mapped
    assert not loaded.index.grids.flags.writeable and not loaded.index.embeddings.flags.writeable
    q = idx.embeddings[:5]
    assert np.array_equal(loaded.index.search(q, 4)[1], idx.search(q, 4)[1])
    np.testing.assert_array_equal(loaded.index.grids, idx.grids)


def _pause():
    time.sleep(0.02)  # file times tick in a few ms: keep each write after the previous one


def test_clean_removes_temp_folders_and_versions_that_never_became_current(tmp_path):
    store = IndexStore(tmp_path, keep=3)
    old = _save(store, _index(seed=0)).manifest.version
    _pause()
    live = _save(store, _index(seed=1)).manifest.version
    _pause()
    orphan = store.save(_index(seed=2), checkpoint_hash="ck", checkpoint_trained=False, catalog_hash="cat",
                        catalog_root="/x", resolution=32, padding=2, make_current=False).manifest.version
    (store.versions_dir / ".tmp-20990101T000000000000Z-dead").mkdir()
    (store.versions_dir / ".tmp-20990101T000000000000Z-dead" / "index.faiss").write_bytes(b"partial")
    assert store.list_versions() == [old, live, orphan]

    assert store.clean(orphans=False) == [".tmp-20990101T000000000000Z-dead"]
    assert store.list_versions() == [old, live, orphan]  # a running rebuild's version is kept
    assert store.clean() == [orphan]
    assert store.list_versions() == [old, live] and store.current_version() == live
    assert store.load().manifest.version == live
    assert store.clean() == []


def test_clean_keeps_a_version_that_was_current_before_a_rollback(tmp_path):
    store = IndexStore(tmp_path, keep=3)
    first = _save(store, _index(seed=0)).manifest.version
    _pause()
    second = _save(store, _index(seed=1)).manifest.version
    _pause()
    store.set_current(first)  # the newer version was live once: not an orphan
    assert store.clean() == []
    assert store.list_versions() == [first, second]


def test_clean_prunes_beyond_keep_and_leaves_a_store_without_current_alone(tmp_path):
    store = IndexStore(tmp_path, keep=1)
    unnamed = store.save(_index(seed=0), checkpoint_hash="ck", checkpoint_trained=False, catalog_hash="cat",
                         catalog_root="/x", resolution=32, padding=2, make_current=False).manifest.version
    assert store.clean() == [] and store.list_versions() == [unnamed]  # nothing to tell orphans by
    store.set_current(unnamed)
    copy = "20000101T000000000000Z-copy"  # an old version (its times copied) left beyond keep
    shutil.copytree(store.versions_dir / unnamed, store.versions_dir / copy)
    assert store.clean() == [copy] and store.list_versions() == [unnamed]
    assert IndexStore(tmp_path / "empty").clean() == []


def test_prefetch_advises_exactly_the_mapped_pages_of_the_rows_asked(tmp_path):
    import mmap

    from index.store import _mapping, _row_ranges, prefetch_rows

    rng = np.random.default_rng(3)
    data = rng.integers(0, 255, size=(300, 4096), dtype=np.uint8)
    np.save(tmp_path / "grids.npy", data)
    mapped = np.load(tmp_path / "grids.npy", mmap_mode="r")
    # the mapping's first byte is the file's: row 0 starts after the .npy header
    mm, first = _mapping(mapped)
    assert first == mapped.offset and len(mm) == (tmp_path / "grids.npy").stat().st_size
    view = mapped[10:]
    assert _mapping(view)[1] == mapped.offset + 10 * 4096  # views keep their place
    rows = np.array([5, 0, 299, 5, 17])
    ranges = _row_ranges(first, 4096, rows, mmap.PAGESIZE)
    assert len(ranges) == 4  # each row once
    for r, (start, length) in zip(sorted(set(rows.tolist())), ranges, strict=True):
        lo, hi = first + r * 4096, first + (r + 1) * 4096
        assert start % mmap.PAGESIZE == 0 and start <= lo and start + length == hi
        assert bytes(mm[lo:hi]) == data[r].tobytes()  # the bytes advised are the row's
    assert prefetch_rows(mapped, rows) == 4
    np.testing.assert_array_equal(mapped[rows], data[rows])  # reading is unchanged
    # nothing to advise for arrays in memory or strided views
    assert prefetch_rows(np.asarray(data), rows) == 0
    assert prefetch_rows(mapped[:, ::2], rows) == 0
