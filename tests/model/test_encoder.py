"""Tests of the siamese encoder: shapes, normalisation, determinism, retrieval of itself, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.encoder import Encoder, EncoderConfig, FrozenEncoder, cpu_bfloat16_supported, embed_numpy

R = 32
ARCH_NAMES = ["paper", "fast"]


def _blobs(n: int, seed: int, r: int = R) -> np.ndarray:
    """n distinct random blobs (unions of 3 ellipsoids) inside the inner grid, (n, r, r, r) bool."""
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(*[np.arange(r)] * 3, indexing="ij"), -1).astype(np.float32)
    out = np.zeros((n, r, r, r), dtype=bool)
    for i in range(n):
        for _ in range(3):
            centre = rng.uniform(0.25 * r, 0.75 * r, 3)
            radii = rng.uniform(0.1 * r, 0.25 * r, 3)
            out[i] |= (((grid - centre) / radii) ** 2).sum(-1) <= 1.0
    return out


def _corrupt(grids: np.ndarray, seed: int, drop: float = 0.2) -> np.ndarray:
    """Drop a share of occupied voxels and shift each grid by -1..1 voxel per axis."""
    rng = np.random.default_rng(seed)
    kept = grids & ~(rng.random(grids.shape) < drop)
    return np.stack(
        [np.roll(g, tuple(rng.integers(-1, 2, 3)), axis=(0, 1, 2)) for g in kept]
    )


def _scales(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = np.abs(rng.normal(size=(n, 3))) + 0.1
    return (s / np.linalg.norm(s, axis=1, keepdims=True)).astype(np.float32)


@pytest.fixture(scope="module", params=ARCH_NAMES)
def encoder(request) -> Encoder:
    torch.manual_seed(0)
    return Encoder(EncoderConfig(request.param)).eval()


def test_paper_network_has_the_authors_parameter_count():
    enc = Encoder(EncoderConfig("paper"))
    # convs 16,384 + 110,592 + 131,072 + 442,368 + 524,288 + 1,769,472; BN 2,242;
    # Linear (8,192 + 3) x 128 + 128 = 1,049,088  ->  about 4.05 M
    assert enc.num_parameters() == 4_045_506
    assert enc.flat_dim == 8192


def test_fast_network_is_much_smaller():
    fast = Encoder(EncoderConfig("fast"))
    assert fast.num_parameters() < 0.3 * Encoder(EncoderConfig("paper")).num_parameters()
    assert fast.flat_dim == 64 * 4**3


@pytest.mark.parametrize("arch", ARCH_NAMES)
@pytest.mark.parametrize("batch,channel_dim", [(1, False), (5, True)])
def test_forward_shape_and_unit_norm(arch, batch, channel_dim):
    torch.manual_seed(1)
    enc = Encoder(EncoderConfig(arch, embed_dim=32)).train()
    shape = (batch, 1, R, R, R) if channel_dim else (batch, R, R, R)
    occ = (torch.rand(shape) > 0.7).float()
    out = enc(occ, torch.rand(batch, 3))
    assert out.shape == (batch, 32)
    torch.testing.assert_close(out.norm(dim=1), torch.ones(batch))
    out.sum().backward()  # differentiable end to end
    assert all(p.grad is not None for p in enc.parameters() if p.requires_grad)


def test_other_resolution_and_scale_dim():
    enc = Encoder(EncoderConfig("fast", embed_dim=16, resolution=16, scale_dim=1)).eval()
    out = enc(torch.zeros(2, 16, 16, 16), torch.ones(2, 1))
    assert out.shape == (2, 16)


def test_eval_mode_is_deterministic_and_batch_size_invariant(encoder):
    occ = _blobs(9, seed=2)
    scale = _scales(9, seed=3)
    a = embed_numpy(encoder, occ, scale, batch_size=9)
    b = embed_numpy(encoder, occ, scale, batch_size=9)
    c = embed_numpy(encoder, occ, scale, batch_size=2)
    d = np.concatenate([embed_numpy(encoder, occ[i : i + 1], scale[i : i + 1]) for i in range(9)])
    assert a.dtype == np.float32 and a.shape == (9, 128)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a, c, atol=2e-5)
    np.testing.assert_allclose(a, d, atol=2e-5)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-5)


def test_embed_numpy_restores_training_mode_and_handles_empty_input():
    enc = Encoder(EncoderConfig("fast")).train()
    out = embed_numpy(enc, np.zeros((0, R, R, R), bool), np.zeros((0, 3), np.float32))
    assert out.shape == (0, 128) and out.dtype == np.float32
    embed_numpy(enc, _blobs(2, seed=4), _scales(2, seed=5))
    assert enc.training
    assert next(enc.parameters()).device.type == "cpu"


def test_each_grid_embeds_nearest_to_itself(encoder):
    """A CAD's own voxels, embedded in another batch order, are its nearest neighbour."""
    db = _blobs(24, seed=6)
    scale = _scales(24, seed=7)
    emb = embed_numpy(encoder, db, scale, batch_size=8)
    perm = np.random.default_rng(8).permutation(24)
    queries = embed_numpy(encoder, db[perm], scale[perm], batch_size=5)
    sims = queries @ emb.T  # (24, 24)
    np.testing.assert_array_equal(sims.argmax(1), perm)
    off = sims.copy()
    off[np.arange(24), perm] = -np.inf
    assert float((sims[np.arange(24), perm] - off.max(1)).min()) > 1e-3  # not a tie


def test_corrupted_grids_retrieve_their_source_without_a_scale_clue(encoder):
    """Partial (20% voxels dropped) and shifted copies find their source, all at one scale, so
    the shape alone must carry the match; random grids of the same density must not."""
    n = 24
    db = _blobs(n, seed=9)
    scale = np.tile(np.float32([1.0, 1.0, 1.0]) / np.sqrt(3.0), (n, 1))
    emb = embed_numpy(encoder, db, scale)
    queries = embed_numpy(encoder, _corrupt(db, seed=10), scale)
    hits = ((queries @ emb.T).argmax(1) == np.arange(n)).mean()
    assert hits >= 0.9
    # control: a shuffled database pairing gives chance-level agreement
    shuffled = np.random.default_rng(11).permutation(n)
    assert ((queries @ emb[shuffled].T).argmax(1) == np.arange(n)).mean() <= 0.2


# ------------------------------------------------------------------ errors
def test_config_validation():
    with pytest.raises(ValueError, match="arch"):
        EncoderConfig("resnet")
    with pytest.raises(ValueError, match="resolution"):
        EncoderConfig("fast", resolution=30)
    with pytest.raises(ValueError, match="embed_dim"):
        EncoderConfig("fast", embed_dim=0)
    with pytest.raises(ValueError, match="unknown keys"):
        EncoderConfig.from_dict({"arch": "fast", "depth": 3})
    cfg = EncoderConfig("paper", embed_dim=64)
    assert EncoderConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    "occ,scale,match",
    [
        (torch.zeros(2, 16, 16, 16), torch.zeros(2, 3), r"\(B, 32, 32, 32\)"),
        (torch.zeros(2, 2, R, R, R), torch.zeros(2, 3), "occupancy"),
        (torch.zeros(2, R, R, R, dtype=torch.bool), torch.zeros(2, 3), "dtype"),
        (torch.zeros(2, R, R, R), torch.zeros(2, 4), "scale"),
        (torch.zeros(2, R, R, R), torch.zeros(3, 3), "scale"),
        (torch.zeros(2, R, R, R), torch.tensor([[0.0, float("nan"), 1.0]] * 2), "non-finite"),
        (torch.full((2, R, R, R), float("inf")), torch.zeros(2, 3), "occupancy.*non-finite"),
    ],
)
def test_forward_rejects_bad_input(occ, scale, match):
    enc = Encoder(EncoderConfig("fast"))
    with pytest.raises(ValueError, match=match):
        enc(occ, scale)


@pytest.mark.parametrize(
    "occ,scale,match",
    [
        (np.zeros((2, 16, 16, 16), bool), np.zeros((2, 3), np.float32), r"\(N, 32, 32, 32\)"),
        (np.zeros((R, R, R), bool), np.zeros((1, 3), np.float32), "occupancy"),
        (np.zeros((2, R, R, R), np.float32), np.zeros((2, 3), np.float32), "bool"),
        (np.zeros((2, R, R, R), bool), np.zeros((2, 2), np.float32), "scale"),
        (np.zeros((2, R, R, R), bool), np.zeros((2, 3), np.int64), "floating"),
        (np.zeros((2, R, R, R), bool), np.full((2, 3), np.inf, np.float32), "non-finite"),
    ],
)
def test_embed_numpy_rejects_bad_input(occ, scale, match):
    enc = Encoder(EncoderConfig("fast"))
    with pytest.raises(ValueError, match=match):
        embed_numpy(enc, occ, scale)
    with pytest.raises(ValueError, match="batch_size"):
        embed_numpy(enc, np.zeros((1, R, R, R), bool), np.zeros((1, 3), np.float32), 0)


def _shipped_encoder() -> Encoder:
    from pathlib import Path

    from model.checkpoint import load_checkpoint

    return load_checkpoint(Path(__file__).resolve().parents[2] / "checkpoints" / "default").encoder.eval()


@pytest.mark.parametrize("source", ["fresh paper", "fresh fast", "shipped checkpoint"])
def test_frozen_encoder_embeds_like_the_eager_one_at_any_batch_size(source):
    """The serving graph (BatchNorm folded into the convolutions) gives the eager embeddings,
    for trained BatchNorm statistics too, at batch sizes other than the traced one."""
    if source == "shipped checkpoint":
        enc = _shipped_encoder()
    else:
        torch.manual_seed(1)
        enc = Encoder(EncoderConfig(source.split()[1])).eval()
    frozen = FrozenEncoder(enc)
    occ, scale = _blobs(65, seed=20), _scales(65, seed=21)
    eager = embed_numpy(enc, occ, scale, batch_size=64)
    for batch in (1, 3, 64):
        got = embed_numpy(frozen, occ, scale, batch_size=batch, device="cpu")
        assert got.shape == (65, 128) and got.dtype == np.float32
        np.testing.assert_allclose(got, eager, atol=2e-5)
    assert frozen.config == enc.config and frozen.device.type == "cpu"


@pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="needs a torch build with oneDNN")
def test_frozen_encoder_runs_its_convolutions_as_onednn_ops_on_cpu():
    """optimize=True (the default) rewrites the graph's convolutions into oneDNN ops, which
    batch 1 needs (PyTorch's own dispatch sends a small 3x3x3 convolution of one grid to its
    slow native kernel); optimize=False keeps the plain frozen graph. Both embed alike."""
    enc = _shipped_encoder()
    optimised, plain = FrozenEncoder(enc), FrozenEncoder(enc, optimize=False)
    assert "prim::mkldnn_convolution" in str(optimised._graph.graph)
    assert "mkldnn" not in str(plain._graph.graph)
    occ, scale = _blobs(5, seed=30), _scales(5, seed=31)
    for batch in (1, 2, 5):
        np.testing.assert_allclose(
            embed_numpy(optimised, occ, scale, batch_size=batch, device="cpu"),
            embed_numpy(plain, occ, scale, batch_size=batch, device="cpu"),
            atol=2e-5,
        )


def test_frozen_encoder_embeds_alike_from_concurrent_threads():
    """The service may call one FrozenEncoder from several encoder threads at once
    (CADRET_ENCODER_WORKERS > 1); the optimised graph's shared oneDNN weights must give each
    caller its own answer."""
    import threading

    frozen = FrozenEncoder(_shipped_encoder())
    inputs = [(_blobs(b, seed=40 + i), _scales(b, seed=50 + i)) for i, b in enumerate((1, 3, 8, 5))]
    expected = [embed_numpy(frozen, occ, sc, batch_size=len(occ), device="cpu") for occ, sc in inputs]
    failures: list[str] = []

    def run(i: int) -> None:
        occ, sc = inputs[i]
        for _ in range(15):
            got = embed_numpy(frozen, occ, sc, batch_size=len(occ), device="cpu")
            if not np.allclose(got, expected[i], atol=1e-5):
                failures.append(f"thread {i}: max diff {np.abs(got - expected[i]).max()}")
                return

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(inputs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures, failures


def test_frozen_encoder_needs_eval_mode_and_runs_where_it_was_frozen():
    enc = Encoder(EncoderConfig("fast"))
    with pytest.raises(ValueError, match="eval mode"):
        FrozenEncoder(enc.train())
    with pytest.raises(ValueError, match="must be an Encoder"):
        FrozenEncoder(object())
    frozen = FrozenEncoder(enc.eval())
    with pytest.raises(ValueError, match="differs from the FrozenEncoder's device"):
        embed_numpy(frozen, _blobs(1, seed=1), _scales(1, seed=1), device="meta")
    out = embed_numpy(frozen, _blobs(2, seed=3), _scales(2, seed=3), device="cpu")
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_embed_numpy_on_cuda_matches_cpu():
    enc = Encoder(EncoderConfig("fast")).eval()
    occ, scale = _blobs(4, seed=12), _scales(4, seed=13)
    np.testing.assert_allclose(
        embed_numpy(enc, occ, scale, device="cuda"), embed_numpy(enc, occ, scale, device="cpu"),
        atol=1e-3,
    )


@pytest.mark.skipif(not cpu_bfloat16_supported(), reason="needs a CPU with native oneDNN bfloat16 (AVX512-BF16 / AMX)")
def test_frozen_encoder_in_bfloat16_embeds_within_a_cosine_of_float32():
    """The bfloat16 serving graph keeps unit-length float32 embeddings at its boundary, each
    within a cosine of 0.9999 of the float32 one, at batch 1 and at a request's 4 headings."""
    enc = _shipped_encoder()
    fast = FrozenEncoder(enc, bfloat16=True)
    assert fast.bfloat16 and not fast.half
    occ, scale = _blobs(12, seed=60), _scales(12, seed=61)
    ref = embed_numpy(enc, occ, scale, batch_size=12)
    for batch in (1, 4, 12):
        got = embed_numpy(fast, occ, scale, batch_size=batch, device="cpu")
        assert got.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-6)
        cos = (got * ref).sum(axis=1)
        assert cos.min() > 0.9999, cos.min()
        assert not np.array_equal(got, ref)  # it does run in another number format
    # the float32 network it was frozen from is left in float32
    assert all(p.dtype == torch.float32 for p in enc.parameters())
    with pytest.raises(ValueError, match="exclude each other"):
        FrozenEncoder(enc, half=True, bfloat16=True)
