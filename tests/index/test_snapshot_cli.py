"""`cadret index versions | export | import`: snapshots between two stores from the command line."""

import io
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np

from cadret.cli import main
from index.faiss_index import CadIndex, CadRecord
from index.store import IndexStore

REPO = Path(__file__).resolve().parents[2]


def _save(store, seed):
    rng = np.random.default_rng(seed)
    recs = [CadRecord(f"s/m{seed}-{i}", "s", f"m{seed}-{i}", "chair", f"s/m{i}/model.obj", (0, 0, 0), (1, 1, 1))
            for i in range(12)]
    idx = CadIndex(rng.normal(size=(12, 8)).astype(np.float32), recs, "flat",
                   grids=rng.integers(0, 256, size=(12, 32**3 // 8), dtype=np.uint8))
    return store.save(idx, checkpoint_hash="ck", checkpoint_trained=False, catalog_hash=f"cat{seed}",
                      catalog_root="/x", resolution=32, padding=2).manifest.version


def test_export_import_between_stores(tmp_path, capsys):
    a, b = IndexStore(tmp_path / "a"), IndexStore(tmp_path / "b")
    va = _save(a, 1)
    vb = _save(b, 2)
    out = tmp_path / "snap.tar"
    assert main(["index", "export", "--store", str(a.root), "--out", str(out)]) == 0
    assert main(["index", "import", str(out), "--store", str(b.root), "--pin", "--activate"]) == 0
    assert f"{va}: added (12 CADs), pinned, live" in capsys.readouterr().out
    assert b.current_version() == va and b.pinned() == {va}
    assert b.load().index.ids == a.load().index.ids
    assert main(["index", "import", str(out), "--store", str(b.root)]) == 0
    assert "already in the store" in capsys.readouterr().out
    assert main(["index", "versions", "--store", str(b.root)]) == 0
    listing = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in listing[1:]] == sorted([va, vb])
    assert "yes" in next(ln for ln in listing if ln.startswith(va))

    # a damaged archive: refused, exit status 2, the member named, nothing added
    data = bytearray(out.read_bytes())
    with tarfile.open(fileobj=io.BytesIO(bytes(data))) as tar:
        info = tar.getmember("idmap.json")
    data[info.offset_data + 5] ^= 0x20
    bad = tmp_path / "bad.tar"
    bad.write_bytes(bytes(data))
    c = IndexStore(tmp_path / "c")
    assert main(["index", "import", str(bad), "--store", str(c.root)]) == 2
    err = capsys.readouterr().err
    assert "snapshot damaged" in err and "idmap.json" in err
    assert c.list_versions() == []
    assert main(["index", "export", "--store", str(a.root), "--version", "nope", "--out", str(bad)]) == 2


def test_export_to_stdout_piped_into_import(tmp_path):
    a = IndexStore(tmp_path / "a")
    va = _save(a, 3)
    run = [sys.executable, "-m", "cadret", "index"]
    exported = subprocess.run(run + ["export", "--store", str(a.root), "--out", "-"], cwd=REPO,
                              capture_output=True, check=True).stdout
    imported = subprocess.run(run + ["import", "-", "--store", str(tmp_path / "b")], cwd=REPO,
                              input=exported, capture_output=True, text=False)
    assert imported.returncode == 0, imported.stderr
    assert IndexStore(tmp_path / "b").list_versions() == [va]
