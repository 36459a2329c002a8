"""IndexStore versions as aliases: listing, rollback, pins through pruning, snapshot archives
(round trip between two stores, damaged and foreign archives refused before adoption)."""

import io
import json
import tarfile

import numpy as np
import pytest

from index.faiss_index import CadIndex, CadRecord
from index.store import FILES, IndexCorruptError, IndexStore
from readers.snapshot import MANIFEST_NAME, SnapshotError


def _index(n=20, seed=0):
    rng = np.random.default_rng(seed)
    emb = rng.normal(size=(n, 8)).astype(np.float32)
    recs = [CadRecord(f"s/m{seed}-{i}", "s", f"m{seed}-{i}", "chair", f"s/m{i}/model.obj", (0.1, 0.2, 0.3),
                      (1.0, 0.5, 0.25)) for i in range(n)]
    grids = rng.integers(0, 256, size=(n, 32**3 // 8), dtype=np.uint8)
    return CadIndex(emb, recs, "flat", grids=grids)


def _save(store, seed, make_current=True):
    return store.save(_index(seed=seed), checkpoint_hash=f"ck{seed}", checkpoint_trained=False,
                      catalog_hash=f"cat{seed}", catalog_root="/x", resolution=32, padding=2,
                      make_current=make_current)


def _archive(store, version) -> bytes:
    size, chunks = store.snapshot(version)
    data = b"".join(chunks)
    assert len(data) == size  # the Content-Length the service announces
    return data


def test_describe_rollback_and_pins_survive_pruning(tmp_path):
    store = IndexStore(tmp_path, keep=2)
    a = _save(store, 1).manifest.version
    store.pin(a)
    b = _save(store, 2).manifest.version
    c = _save(store, 3).manifest.version
    d = _save(store, 4).manifest.version
    # keep=2 unpinned (the live d and c); b pruned; a pinned, so kept
    assert store.list_versions() == [a, c, d]
    infos = {i.version: i for i in store.describe_versions()}
    assert [v for v, i in infos.items() if i.live] == [d]
    assert infos[a].pinned and not infos[c].pinned
    assert infos[c].manifest.count == 20 and infos[c].manifest.checkpoint_hash == "ck3"
    assert infos[a].manifest.catalog_hash == "cat1"
    assert b not in infos
    store.set_current(a)  # a rollback: the pinned old version goes live
    assert store.current_version() == a
    assert store.load().index.ids == _index(seed=1).ids
    store.pin(a, pinned=False)
    _save(store, 5)
    assert a not in store.list_versions()  # unpinned and oldest: pruned now
    with pytest.raises(KeyError):
        store.pin("20990101T000000000000Z-deadbeef")
    with pytest.raises(KeyError):
        store.pin("../../etc")


def test_snapshot_round_trip_between_two_stores(tmp_path):
    src = IndexStore(tmp_path / "a")
    saved = _save(src, 1)
    version = saved.manifest.version
    data = _archive(src, version)
    assert data == _archive(src, version)  # byte-deterministic
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:  # a plain tar any tool reads
        names = tar.getnames()
        listed = json.load(tar.extractfile(MANIFEST_NAME))
    assert names == [MANIFEST_NAME, "manifest.json", *FILES]
    assert listed["meta"]["version"] == version and set(listed["members"]) == set(names[1:])

    dst = IndexStore(tmp_path / "b")
    _save(dst, 9)
    manifest, added = dst.import_snapshot(io.BytesIO(data))
    assert added and manifest.version == version
    assert dst.current_version() != version  # adopted, not live
    dst.set_current(version)
    loaded = dst.load()
    q = saved.index.embeddings[:5]
    assert loaded.index.ids == saved.index.ids
    assert np.array_equal(loaded.index.search(q, 4)[1], saved.index.search(q, 4)[1])
    np.testing.assert_array_equal(loaded.index.grids, saved.index.grids)
    # the same archive again: nothing to add
    assert dst.import_snapshot(io.BytesIO(data)) == (manifest, False)
    assert not list((tmp_path / "b" / ".imports").iterdir())


def _tamper(data: bytes, member: str) -> bytes:
    """Flips one byte in the middle of ``member``'s data."""
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        info = tar.getmember(member)
    out = bytearray(data)
    out[info.offset_data + info.size // 2] ^= 0xFF
    return bytes(out)


@pytest.mark.parametrize("member", ["manifest.json", *FILES])
def test_damaged_snapshot_refused_naming_member(tmp_path, member):
    src = IndexStore(tmp_path / "a")
    version = _save(src, 1).manifest.version
    bad = _tamper(_archive(src, version), member)
    dst = IndexStore(tmp_path / "b")
    with pytest.raises(SnapshotError) as err:
        dst.import_snapshot(io.BytesIO(bad))
    assert err.value.problem == "damaged" and err.value.member == member
    assert dst.list_versions() == []  # nothing adopted


def test_truncated_and_foreign_archives_refused(tmp_path):
    src = IndexStore(tmp_path / "a")
    version = _save(src, 1).manifest.version
    data = _archive(src, version)
    dst = IndexStore(tmp_path / "b")
    with pytest.raises(SnapshotError) as err:
        dst.import_snapshot(io.BytesIO(data[: len(data) // 2]))
    assert err.value.problem == "damaged"
    with pytest.raises(SnapshotError) as err:
        dst.import_snapshot(io.BytesIO(b"PK\x03\x04 not a tar at all" * 40))
    assert err.value.problem == "foreign"
    # a valid tar of somebody else's files
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("index.faiss")
        info.size = 3
        tar.addfile(info, io.BytesIO(b"abc"))
    with pytest.raises(SnapshotError, match="not a cadret snapshot") as err:
        dst.import_snapshot(io.BytesIO(buf.getvalue()))
    assert err.value.problem == "foreign"
    # another store format: refused as foreign, even with every checksum right
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        listed = json.load(tar.extractfile(MANIFEST_NAME))
        members = [(m, tar.extractfile(m).read()) for m in tar.getnames()[1:]]
    listed["meta"]["store_format"] = 99
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for name, blob in [(MANIFEST_NAME, json.dumps(listed).encode())] + members:
            info = tarfile.TarInfo(name)
            info.size = len(blob)
            tar.addfile(info, io.BytesIO(blob))
    with pytest.raises(SnapshotError, match="store format 99") as err:
        dst.import_snapshot(io.BytesIO(buf.getvalue()))
    assert err.value.problem == "foreign"
    assert dst.list_versions() == []


def test_import_refuses_a_different_version_of_the_same_name(tmp_path):
    src = IndexStore(tmp_path / "a")
    version = _save(src, 1).manifest.version
    data = _archive(src, version)
    dst = IndexStore(tmp_path / "b")
    dst.import_snapshot(io.BytesIO(data))
    # the same name, other files (the id map rewritten, its checksum updated)
    folder = dst.versions_dir / version
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["files"]["idmap.json"]["sha256"] = "0" * 64
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(FileExistsError):
        dst.import_snapshot(io.BytesIO(data))


@pytest.mark.parametrize("name", FILES)
def test_a_damaged_version_is_never_exported(tmp_path, name):
    store = IndexStore(tmp_path)
    saved = _save(store, 1)
    path = saved.path / name
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(IndexCorruptError, match=name):
        store.snapshot(saved.manifest.version)
    path.unlink()
    with pytest.raises(IndexCorruptError, match="missing"):
        store.snapshot(saved.manifest.version)
