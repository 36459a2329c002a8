"""A checkpoint whose encoder reads the known-empty channel (``EncoderConfig.free_space``): the
index embeds each CAD with its complement, and queries (sent without a mask) with zeros."""

from __future__ import annotations

import numpy as np
import torch

from model.checkpoint import load_checkpoint, save_checkpoint
from model.encoder import Encoder, EncoderConfig, embed_cads, embed_numpy


def test_the_index_embeds_cads_with_their_free_space_and_queries_without(tmp_path, cad_db, db_ids, helpers):
    from service.serving_index import build_serving_index
    from service.settings import Settings

    torch.manual_seed(0)
    ckpt = tmp_path / "ckpt"
    save_checkpoint(ckpt, Encoder(EncoderConfig("fast", free_space=True)).eval(), {"trained": False})
    loaded = load_checkpoint(ckpt)
    settings = Settings(cad_root=cad_db, checkpoint=ckpt, cache_dir=tmp_path / "cache", torch_threads=2,
                        query_precision="float32")
    serving = build_serving_index(settings, cad_db, ckpt, "flat").serving

    vox = [helpers.cad_voxels(cad_db, cad_id) for cad_id in db_ids[:6]]
    occ = np.stack([v.occupancy for v in vox])
    scale = np.stack([v.scale for v in vox]).astype(np.float32)
    rows = [serving.index.row_of(cad_id) for cad_id in db_ids[:6]]
    np.testing.assert_allclose(serving.index.embeddings[rows], embed_cads(loaded.encoder, occ, scale), atol=1e-5)
    # the free channel is read: without it the same grids embed elsewhere
    assert np.abs(serving.index.embeddings[rows] - embed_numpy(loaded.encoder, occ, scale)).max() > 1e-3
    served = embed_numpy(serving.encoder, occ, scale)  # the service's query encoder: zeros channel
    np.testing.assert_allclose(served, embed_numpy(loaded.encoder, occ, scale), atol=1e-5)
