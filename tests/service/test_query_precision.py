"""The query encoder's number format (CADRET_QUERY_PRECISION): bfloat16 where the CPU runs it
natively and it stays within a cosine of float32 on the index's own CADs, float32 otherwise;
the answers agree with float32's."""

from __future__ import annotations

import numpy as np
import pytest

from model.checkpoint import load_checkpoint
from model.encoder import cpu_bfloat16_supported, embed_numpy
from service import serving_index
from service.serving_index import query_encoder

needs_bf16 = pytest.mark.skipif(not cpu_bfloat16_supported(), reason="needs a CPU with native oneDNN bfloat16")


def _encoder(checkpoint_dir):
    return load_checkpoint(checkpoint_dir).encoder.eval()


def test_float32_is_float32_and_bad_values_are_refused(checkpoint_dir):
    enc = _encoder(checkpoint_dir)
    assert not query_encoder(enc, "float32").bfloat16
    with pytest.raises(ValueError, match="`precision`"):
        query_encoder(enc, "fp8")


def test_the_setting_reads_its_environment_variable_and_names_a_bad_value(monkeypatch):
    from pydantic import ValidationError

    from service.settings import Settings

    assert Settings().query_precision == "auto"
    monkeypatch.setenv("CADRET_QUERY_PRECISION", "float32")
    assert Settings().query_precision == "float32"
    monkeypatch.setenv("CADRET_QUERY_PRECISION", "half")
    with pytest.raises(ValidationError, match="query_precision"):
        Settings()


@needs_bf16
def test_auto_takes_bfloat16_only_within_the_probe_cosine(checkpoint_dir, monkeypatch):
    """auto checks bfloat16 against float32 on probe grids: kept at the shipped threshold,
    refused when the threshold is above what bfloat16 reaches."""
    enc = _encoder(checkpoint_dir)
    assert query_encoder(enc, "auto").bfloat16
    assert query_encoder(enc, "bfloat16").bfloat16
    monkeypatch.setattr(serving_index, "PRECISION_MIN_COSINE", 1.0 + 1e-9)
    assert not query_encoder(enc, "auto").bfloat16
    assert query_encoder(enc, "bfloat16").bfloat16  # asked for explicitly: no check


@needs_bf16
def test_bfloat16_answers_like_float32(make_client, cad_db, db_ids, helpers):
    """The same requests through a float32 and a bfloat16 service: the same CADs in the same
    order, scores within 1e-4, every CAD's own grid first."""
    objects = []
    for cad_id in db_ids[::4]:
        vox = helpers.cad_voxels(cad_db, cad_id)
        objects.append(helpers.packed_object(vox.occupancy, vox.scale))
    answers = {}
    for precision in ("float32", "bfloat16"):
        client = make_client(query_precision=precision)
        response = client.post("/retrieve", json={"objects": objects, "top_k": 5})
        assert response.status_code == 200, response.text
        answers[precision] = response.json()["results"]
    for cad_id, a, b in zip(db_ids[::4], answers["float32"], answers["bfloat16"], strict=True):
        assert a["matches"][0]["cad_id"] == b["matches"][0]["cad_id"] == cad_id
        assert [m["cad_id"] for m in a["matches"]] == [m["cad_id"] for m in b["matches"]]
        np.testing.assert_allclose([m["score"] for m in a["matches"]], [m["score"] for m in b["matches"]],
                                   atol=1e-4)
        np.testing.assert_allclose([m["similarity"] for m in a["matches"]],
                                   [m["similarity"] for m in b["matches"]], atol=1e-3)


def test_probe_cosine_reads_the_index_grids(checkpoint_dir):
    """The probes are the index's own CADs when it holds grids (unpacked surface shells)."""
    from geometry.overlap import pack_grids
    from model.encoder import FrozenEncoder

    enc = _encoder(checkpoint_dir)
    rng = np.random.default_rng(3)
    grids = rng.random((20, 32, 32, 32)) < 0.2

    class Index:  # the two attributes the probe reads, as CadIndex holds them
        size = 20
        scales = np.full((20, 3), 1 / np.sqrt(3), np.float32)

    Index.grids = pack_grids(grids)
    same = FrozenEncoder(enc)
    assert serving_index._probe_cosine(enc, same, Index) == pytest.approx(1.0, abs=1e-5)
    # a different network is far from it on the same probes
    other = FrozenEncoder(load_checkpoint(checkpoint_dir).encoder.eval().apply(_scramble))
    assert serving_index._probe_cosine(enc, other, Index) < 0.99
    ref = embed_numpy(enc, grids[:1], Index.scales[:1])
    assert ref.shape == (1, 128)


def _scramble(module):
    import torch

    if isinstance(module, torch.nn.Conv3d):
        with torch.no_grad():
            module.weight.mul_(-1.0)
