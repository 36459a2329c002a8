"""A checkpoint whose scans have their own tower (``EncoderConfig.towers``): the service embeds
queries with the scan side and the index with the CAD side."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.checkpoint import load_checkpoint, save_checkpoint
from model.encoder import Encoder, EncoderConfig, embed_numpy


@pytest.mark.parametrize("towers", ["split", "split-bn"])
def test_queries_take_the_scan_tower_and_the_index_the_cad_tower(tmp_path, cad_db, db_ids, helpers, towers):
    from service.serving_index import build_serving_index
    from service.settings import Settings

    torch.manual_seed(0)
    enc = Encoder(EncoderConfig("fast", towers=towers))
    enc.train()
    enc.query_side()(torch.rand(4, 32, 32, 32), torch.rand(4, 3))  # scan-side BN statistics of their own
    ckpt = tmp_path / "ckpt"
    save_checkpoint(ckpt, enc.eval(), {"trained": False})
    loaded = load_checkpoint(ckpt)
    settings = Settings(cad_root=cad_db, checkpoint=ckpt, cache_dir=tmp_path / "cache", torch_threads=2,
                        query_precision="float32")
    serving = build_serving_index(settings, cad_db, ckpt, "flat").serving

    vox = [helpers.cad_voxels(cad_db, cad_id) for cad_id in db_ids[:6]]
    occ = np.stack([v.occupancy for v in vox])
    scale = np.stack([v.scale for v in vox]).astype(np.float32)
    served = embed_numpy(serving.encoder, occ, scale)
    np.testing.assert_allclose(served, embed_numpy(loaded.encoder.query_side(), occ, scale), atol=1e-5)
    assert np.abs(served - embed_numpy(loaded.encoder, occ, scale)).max() > 1e-2
    rows = [serving.index.row_of(cad_id) for cad_id in db_ids[:6]]
    np.testing.assert_allclose(serving.index.embeddings[rows], embed_numpy(loaded.encoder, occ, scale), atol=1e-5)
