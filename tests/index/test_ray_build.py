"""`cadret index build --engine ray`: a local Ray instance fills the caches, and the index built
from them equals the local build bit for bit (skipped when Ray is not installed)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ray.data")


@pytest.fixture(scope="module")
def small_db(tmp_path_factory):
    from synth.cads import generate_database

    root = tmp_path_factory.mktemp("raydb") / "db"
    generate_database(root, count=4, seed=5, workers=1)
    return root


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    import torch

    from model.checkpoint import save_checkpoint
    from model.encoder import Encoder, EncoderConfig

    path = tmp_path_factory.mktemp("rayck") / "fast-seed2"
    torch.manual_seed(2)
    save_checkpoint(path, Encoder(EncoderConfig(arch="fast")), {"trained": False, "seed": 2})
    return path


def test_ray_build_equals_the_local_build_bit_for_bit(tmp_path, small_db, checkpoint):
    import ray

    from index.build import load_or_build
    from index.ray_build import fill_caches_with_ray
    from model.checkpoint import load_checkpoint

    local, _ = load_or_build(small_db, load_checkpoint(checkpoint), tmp_path / "local", workers=1)

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        filled = fill_caches_with_ray(small_db, checkpoint, tmp_path / "ray", batch=64, voxel_batch=1)
    finally:
        ray.shutdown()
    assert (filled.voxelized, filled.embedded, filled.skipped) == (4, 4, [])
    remote, result = load_or_build(small_db, load_checkpoint(checkpoint), tmp_path / "ray", workers=1)
    # the driver found every voxel grid and embedding in the caches Ray filled
    assert (result.voxelized, result.embedded) == (0, 0)

    for name in ("embeddings.npy", "grids.npy", "idmap.json", "index.faiss"):
        assert (remote.path / name).read_bytes() == (local.path / name).read_bytes(), name
    queries = np.asarray(local.index.embeddings[:4])
    for a, b in zip(local.index.search(queries, 5), remote.index.search(queries, 5), strict=True):
        assert np.array_equal(a, b)
    # the cache files themselves are the local ones, under the same content keys
    for sub in ("voxels", "embeddings"):
        local_files = sorted(p.relative_to(tmp_path / "local" / sub) for p in (tmp_path / "local" / sub).rglob("*.np*"))
        ray_files = sorted(p.relative_to(tmp_path / "ray" / sub) for p in (tmp_path / "ray" / sub).rglob("*.np*"))
        assert local_files == ray_files and len(local_files) == 4
        for rel in local_files:
            assert (tmp_path / "ray" / sub / rel).read_bytes() == (tmp_path / "local" / sub / rel).read_bytes(), rel
