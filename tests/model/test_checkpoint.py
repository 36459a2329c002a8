"""Tests of checkpoint save/load: round trip, content hash, atomic replace, damage detection."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from model.checkpoint import (
    CheckpointError,
    content_hash,
    load_checkpoint,
    save_checkpoint,
)
from model.encoder import Encoder, EncoderConfig, embed_numpy


def _encoder(arch: str = "fast", seed: int = 0, **kw) -> Encoder:
    torch.manual_seed(seed)
    enc = Encoder(EncoderConfig(arch, **kw))
    # non-trivial BN running statistics, so buffers are checked too
    enc.train()
    enc(torch.rand(4, 32, 32, 32), torch.rand(4, 3))
    return enc.eval()


def _inputs(n: int = 3):
    rng = np.random.default_rng(1)
    return rng.random((n, 32, 32, 32)) > 0.8, rng.random((n, 3)).astype(np.float32)


@pytest.mark.parametrize("arch", ["fast", "paper"])
def test_round_trip_gives_the_same_embeddings_config_and_record(tmp_path, arch):
    enc = _encoder(arch)
    record = {"command": "cadret train ...", "data_seed": 7, "metrics": {"top1": 0.5}}
    chash = save_checkpoint(tmp_path / "ckpt", enc, record)
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == [
        "config.json", "record.json", "weights.pt"
    ]
    loaded = load_checkpoint(tmp_path / "ckpt")
    assert loaded.config == enc.config
    assert loaded.record == record
    assert loaded.content_hash == chash and len(chash) == 64
    assert not loaded.encoder.training
    occ, scale = _inputs()
    np.testing.assert_array_equal(embed_numpy(loaded.encoder, occ, scale),
                                  embed_numpy(enc, occ, scale))
    doc = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert doc["encoder"] == enc.config.to_dict() and doc["format_version"] == 1
    weights = (tmp_path / "ckpt" / "weights.pt").read_bytes()
    assert content_hash(enc.config, weights) == chash


def test_content_hash_is_reproducible_and_identifies_the_model(tmp_path):
    a = save_checkpoint(tmp_path / "a", _encoder(seed=0), {"run": 1})
    b = save_checkpoint(tmp_path / "b", _encoder(seed=0), {"run": 2})  # record not hashed
    c = save_checkpoint(tmp_path / "c", _encoder(seed=1), {"run": 1})
    assert a == b
    assert a != c


def test_saving_replaces_an_existing_checkpoint_and_leaves_no_temporaries(tmp_path):
    save_checkpoint(tmp_path / "ckpt", _encoder(seed=0), {"v": 1})
    new = save_checkpoint(tmp_path / "ckpt", _encoder(seed=1), {"v": 2})
    loaded = load_checkpoint(tmp_path / "ckpt")
    assert loaded.record == {"v": 2} and loaded.content_hash == new
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]


def test_checkpoint_files_have_plain_file_permissions(tmp_path):
    import stat

    save_checkpoint(tmp_path / "ckpt", _encoder(seed=0), {"v": 1})
    (tmp_path / "plain").write_bytes(b"")
    plain = stat.S_IMODE((tmp_path / "plain").stat().st_mode)
    files = sorted((tmp_path / "ckpt").iterdir())
    assert [p.name for p in files] == ["config.json", "record.json", "weights.pt"]
    assert {stat.S_IMODE(p.stat().st_mode) for p in files} == {plain}


def test_failed_save_keeps_the_old_checkpoint(tmp_path):
    old = save_checkpoint(tmp_path / "ckpt", _encoder(seed=0), {"v": 1})
    with pytest.raises(ValueError, match="record"):
        save_checkpoint(tmp_path / "ckpt", _encoder(seed=1), {"bad": float("nan")})
    with pytest.raises(ValueError, match="record"):
        save_checkpoint(tmp_path / "ckpt", _encoder(seed=1), {"bad": object()})
    assert load_checkpoint(tmp_path / "ckpt").content_hash == old
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]


@pytest.mark.parametrize("name", ["weights.pt", "record.json"])
def test_a_damaged_file_is_named(tmp_path, name):
    save_checkpoint(tmp_path / "ckpt", _encoder(), {"v": 1})
    path = tmp_path / "ckpt" / name
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=name):
        load_checkpoint(tmp_path / "ckpt")


def test_truncated_weights_and_missing_files_are_named(tmp_path):
    save_checkpoint(tmp_path / "ckpt", _encoder(), {})
    weights = tmp_path / "ckpt" / "weights.pt"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="weights.pt"):
        load_checkpoint(tmp_path / "ckpt")
    weights.unlink()
    with pytest.raises(CheckpointError, match="weights.pt.*missing"):
        load_checkpoint(tmp_path / "ckpt")
    with pytest.raises(CheckpointError, match="config.json.*missing"):
        load_checkpoint(tmp_path / "nowhere")


def test_damaged_or_foreign_config_json_is_named(tmp_path):
    save_checkpoint(tmp_path / "ckpt", _encoder(), {})
    cfg = tmp_path / "ckpt" / "config.json"
    good = cfg.read_text()
    cfg.write_text(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="config.json.*invalid JSON"):
        load_checkpoint(tmp_path / "ckpt")
    doc = json.loads(good)
    doc["format_version"] = 99
    cfg.write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="format_version"):
        load_checkpoint(tmp_path / "ckpt")
    doc = json.loads(good)
    doc["encoder"]["embed_dim"] = 64  # edited config, hash not updated
    cfg.write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="content_hash"):
        load_checkpoint(tmp_path / "ckpt")


def _forge_config(ckpt, **changes) -> None:
    """Rewrite config.json for another config with consistent hashes (a foreign checkpoint)."""
    cfg = ckpt / "config.json"
    doc = json.loads(cfg.read_text())
    doc["encoder"].update(changes)
    config = EncoderConfig.from_dict(doc["encoder"])
    weights = (ckpt / "weights.pt").read_bytes()
    doc["content_hash"] = content_hash(config, weights)
    doc["files"]["weights.pt"] = hashlib.sha256(weights).hexdigest()
    cfg.write_text(json.dumps(doc))


@pytest.mark.parametrize("changes", [{"arch": "paper"}, {"embed_dim": 64}, {"scale_dim": 1}])
def test_weights_from_another_config_give_a_clear_error(tmp_path, changes):
    save_checkpoint(tmp_path / "ckpt", _encoder("fast"), {})
    _forge_config(tmp_path / "ckpt", **changes)
    with pytest.raises(ValueError, match="checkpoint from another config"):
        load_checkpoint(tmp_path / "ckpt")


def test_expected_config_mismatch(tmp_path):
    save_checkpoint(tmp_path / "ckpt", _encoder("fast"), {})
    load_checkpoint(tmp_path / "ckpt", expected_config=EncoderConfig("fast"))
    with pytest.raises(ValueError, match="checkpoint from another config"):
        load_checkpoint(tmp_path / "ckpt", expected_config=EncoderConfig("paper"))


def test_weights_only_load_refuses_pickled_code(tmp_path):
    save_checkpoint(tmp_path / "ckpt", _encoder(), {})
    ckpt = tmp_path / "ckpt"
    torch.save({"payload": _encoder()}, ckpt / "weights.pt")  # a whole module: needs pickle
    _forge_config(ckpt)
    with pytest.raises(CheckpointError, match="weights.pt"):
        load_checkpoint(ckpt)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="encoder"):
        save_checkpoint(tmp_path / "x", torch.nn.Linear(2, 2), {})
    with pytest.raises(ValueError, match="record"):
        save_checkpoint(tmp_path / "x", _encoder(), [1, 2])
