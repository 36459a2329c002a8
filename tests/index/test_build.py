"""Index building from a real synthetic database: caches, warm loads, validation, CLI."""

from __future__ import annotations

import shutil

import numpy as np
import pytest


@pytest.fixture(scope="module")
def cads(tmp_path_factory):
    from synth.cads import generate_database

    root = tmp_path_factory.mktemp("idx") / "db"
    generate_database(root, count=24, seed=3, workers=1)
    return root


def _checkpoint(path, seed):
    import torch

    from model.checkpoint import load_checkpoint, save_checkpoint
    from model.encoder import Encoder, EncoderConfig

    torch.manual_seed(seed)
    save_checkpoint(path, Encoder(EncoderConfig(arch="fast")), {"trained": False, "seed": seed})
    return load_checkpoint(path)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return _checkpoint(tmp_path_factory.mktemp("ck") / "a", 0)


def test_build_then_warm_then_new_checkpoint(tmp_path, cads, ckpt):
    from index.build import load_or_build

    cache = tmp_path / "cache"
    stored, result = load_or_build(cads, ckpt, cache)
    assert result is not None and result.voxelized == 24 and result.embedded == 24
    assert stored.index.size == 24 and stored.manifest.checkpoint_trained is False
    again, none = load_or_build(cads, ckpt, cache)
    assert none is None and again.manifest.version == stored.manifest.version
    # each CAD's real size, from its params file, survives the store
    import json

    for record in again.index.records[:5]:
        params = json.loads((cads / record.cad_id / "models" / "model_normalized.params.json").read_text())
        assert record.metric_extents == tuple(params["metric_extents"])
    assert np.allclose(again.index.metric_sizes, stored.index.metric_sizes) and np.all(again.index.metric_sizes > 0)
    # another checkpoint: re-embeds everything, re-voxelises nothing
    other = _checkpoint(tmp_path / "b", 1)
    rebuilt, result = load_or_build(cads, other, cache)
    assert result.voxelized == 0 and result.embedded == 24
    assert rebuilt.manifest.checkpoint_hash == other.content_hash != ckpt.content_hash
    # back to the first checkpoint: everything from the caches
    back, result = load_or_build(cads, ckpt, cache)
    assert result.voxelized == 0 and result.embedded == 0
    assert np.allclose(back.index.embeddings, stored.index.embeddings)


def test_new_cad_embeds_only_it_and_bad_mesh_is_skipped(tmp_path, cads, ckpt):
    from index.build import load_or_build

    db = tmp_path / "db"
    shutil.copytree(cads, db)
    cache = tmp_path / "cache"
    load_or_build(db, ckpt, cache)
    src = next((db / "03001627").iterdir())
    shutil.copytree(src, db / "03001627" / "zz-copy")
    broken = db / "03001627" / "zz-broken" / "models"
    broken.mkdir(parents=True)
    (broken / "model_normalized.obj").write_text("this is not an obj\n")
    stored, result = load_or_build(db, ckpt, cache)
    # the copy has the same mesh bytes: content-keyed caches already hold it
    assert result.voxelized == 0 and result.embedded == 0
    assert stored.index.size == 25
    assert [s["path"] for s in stored.manifest.skipped] == ["03001627/zz-broken/models/model_normalized.obj"]


def test_validation_rejects_foreign_encoder(tmp_path, cads, ckpt):
    from index.build import IndexValidationError, build_index, scan_catalog, validate_index

    cache = tmp_path / "cache"
    result = build_index(scan_catalog(cads), ckpt.encoder, ckpt.content_hash, cache)
    validate_index(result, ckpt.encoder, cache, expected_count=24)
    with pytest.raises(IndexValidationError, match="expected 23"):
        validate_index(result, ckpt.encoder, cache, expected_count=23)
    other = _checkpoint(tmp_path / "c", 5)
    with pytest.raises(IndexValidationError, match="retrieves"):
        validate_index(result, other.encoder, cache)


def test_cli_index_build(tmp_path, cads, ckpt, capsys):
    from cadret.cli import main
    from index.store import IndexStore

    out = tmp_path / "store"
    ck_dir = tmp_path / "ck"
    _checkpoint(ck_dir, 0)
    args = ["index", "build", "--cads", str(cads), "--checkpoint", str(ck_dir), "--out", str(out),
            "--cache-dir", str(tmp_path / "cache"), "--index-type", "hnsw"]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "24 CADs" in captured.out
    assert "cad/s" not in captured.err  # stderr is no terminal here: no progress bars
    assert IndexStore(out).load().manifest.index_type == "hnsw"
    assert main(args) == 0
    assert "already up to date" in capsys.readouterr().out


def test_voxelising_on_two_processes_builds_the_same_index(tmp_path, cads, ckpt):
    from index.build import load_or_build

    one, r1 = load_or_build(cads, ckpt, tmp_path / "one", workers=1)
    two, r2 = load_or_build(cads, ckpt, tmp_path / "two", workers=2)
    assert r1.voxelized == r2.voxelized == 24
    for name in ("embeddings.npy", "grids.npy", "idmap.json", "index.faiss"):
        assert (one.path / name).read_bytes() == (two.path / name).read_bytes(), name


def test_device_resolution_and_auto_index_type(tmp_path, cads, ckpt):
    import torch

    from index.build import load_or_build, resolve_device

    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="device"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="cuda"):
            resolve_device("cuda")
    stored, _ = load_or_build(cads, ckpt, tmp_path / "c", index_type="auto", device="auto", workers=1)
    assert stored.manifest.index_type == "flat"  # 24 CADs: exact search
    again, result = load_or_build(cads, ckpt, tmp_path / "c", index_type="auto", workers=1)
    assert result is None and again.manifest.version == stored.manifest.version  # auto matches flat
