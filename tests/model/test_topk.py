"""Tests of the perturbed top-k operator against hard top-k, closed forms and finite differences.

Monte-Carlo tolerances come from the estimator's standard error: every check replicates one
score row R times (independent noise per row), takes the per-row estimates, and compares the
mean against the reference within Z_TOL standard errors of the mean.
"""

from __future__ import annotations

import math

import pytest
import torch

from model.topk import antithetic_noise, perturbed_topk, soft_topk

DT = torch.float64
Z_TOL = 4.5  # |error| / standard error allowed; a correct estimator fails this ~1e-5 of the time


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _phi(x: float) -> float:
    return math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)


def _Phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def _mean_and_se(per_row: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and standard error over dim 0 of independent per-row estimates."""
    r = per_row.shape[0]
    return per_row.mean(0), per_row.std(0) / math.sqrt(r)


def _naive_onehot(scores, k, num_samples, sigma, seed, order):
    """Reference: explicit (B, n, k, d) one-hot and noise drawn exactly as the operator does."""
    b, d = scores.shape
    half = antithetic_noise(
        b, num_samples, d, generator=_gen(seed), dtype=scores.dtype, device=scores.device
    )
    noise = torch.cat([half, -half], dim=1)[:, :num_samples]  # (B, n, d)
    perturbed = scores.unsqueeze(1) + sigma * noise
    if order == "rank":
        idx = perturbed.topk(k, dim=-1, sorted=True).indices
    else:
        idx = perturbed.topk(k, dim=-1).indices.sort(dim=-1).values
    onehot = torch.nn.functional.one_hot(idx, d).to(scores.dtype)  # (B, n, k, d)
    jac = torch.einsum("bnki,bne->bkie", onehot, noise) / (num_samples * sigma)  # (B, k, d, d)
    return onehot.mean(1), jac


# ------------------------------------------------------------------ forward
@pytest.mark.parametrize("order", ["index", "rank"])
@pytest.mark.parametrize("b,d,k", [(1, 2, 1), (3, 7, 3), (5, 16, 16), (2, 64, 5)])
def test_shape_rows_sum_to_one_and_range(b, d, k, order):
    scores = torch.randn(b, d, generator=_gen(0))
    y = perturbed_topk(scores, k, num_samples=101, sigma=0.3, generator=_gen(1), order=order)
    assert y.shape == (b, k, d)
    torch.testing.assert_close(y.sum(-1), torch.ones(b, k), rtol=0, atol=1e-6)
    assert float(y.min()) >= 0.0 and float(y.max()) <= 1.0
    # each entry is selected at most once per sample: the k rows of one column sum to <= 1
    assert float(y.sum(1).max()) <= 1.0 + 1e-6


@pytest.mark.parametrize("order", ["index", "rank"])
def test_forward_tends_to_hard_topk_as_sigma_vanishes(order):
    scores = torch.randn(6, 20, generator=_gen(2), dtype=DT)  # gaps >> 1e-9
    k = 4
    y = perturbed_topk(scores, k, num_samples=50, sigma=1e-9, generator=_gen(3), order=order)
    idx = scores.topk(k, dim=-1, sorted=True).indices
    if order == "index":
        idx = idx.sort(-1).values
    hard = torch.nn.functional.one_hot(idx, 20).to(DT)  # (B, k, d)
    torch.testing.assert_close(y, hard, rtol=0, atol=0)
    # and the default target operator agrees on well-separated scores
    torch.testing.assert_close(soft_topk(scores, k, order=order, generator=_gen(4)), hard)


def test_rank_and_index_orders_hold_the_same_set():
    scores = torch.randn(4, 12, generator=_gen(5), dtype=DT)
    a = perturbed_topk(scores, 3, 200, 0.2, _gen(6), order="index")
    b = perturbed_topk(scores, 3, 200, 0.2, _gen(6), order="rank")
    torch.testing.assert_close(a.sum(1), b.sum(1))  # same selected sets, per sample
    assert not torch.allclose(a, b)


@pytest.mark.parametrize("delta", [0.0, 0.03, -0.07, 0.12])
def test_forward_closed_form_k1_d2(delta):
    sigma, n, r = 0.05, 1000, 300
    scores = torch.tensor([[delta, 0.0]], dtype=DT).repeat(r, 1)
    y = perturbed_topk(scores, 1, n, sigma, _gen(7))  # (R, 1, 2)
    mean, se = _mean_and_se(y[:, 0, 0])
    expected = _Phi(delta / (sigma * math.sqrt(2.0)))
    # the binomial standard error bounds the antithetic one from above; floor it for p ~ 0, 1
    se = max(float(se), math.sqrt(expected * (1 - expected) / (n * r)), 1e-4)
    assert abs(float(mean) - expected) <= Z_TOL * se


def test_seeded_reproducible_and_seed_sensitive():
    scores = torch.randn(3, 10, generator=_gen(8))
    a = perturbed_topk(scores, 3, 100, 0.5, _gen(9))
    b = perturbed_topk(scores, 3, 100, 0.5, _gen(9))
    c = perturbed_topk(scores, 3, 100, 0.5, _gen(10))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_soft_topk_carries_no_gradient():
    scores = torch.randn(2, 5, requires_grad=True)
    y = soft_topk(scores, 2, sigma=0.1, num_samples=10, generator=_gen(11))
    assert not y.requires_grad
    with pytest.raises(TypeError):
        soft_topk(scores, 2, 0.1, 10)  # keyword-only: sigma / num_samples cannot be swapped


# ------------------------------------------------------------------ backward
@pytest.mark.parametrize("delta", [0.0, 0.04, -0.09])
def test_backward_closed_form_k1_d2(delta):
    sigma, n, r = 0.05, 1000, 300
    scores = torch.tensor([[delta, 0.0]], dtype=DT).repeat(r, 1).requires_grad_()
    y = perturbed_topk(scores, 1, n, sigma, _gen(12))
    y[:, 0, 0].sum().backward()  # each row's gradient of its own E[Y[0, 0]]
    mean, se = _mean_and_se(scores.grad)
    c = sigma * math.sqrt(2.0)
    dphi = _phi(delta / c) / c  # d/ds0 Phi((s0 - s1) / (sigma sqrt 2)); d/ds1 is its negative
    expected = torch.tensor([dphi, -dphi], dtype=DT)
    assert torch.all((mean - expected).abs() <= Z_TOL * se), (mean, expected, se)


@pytest.mark.parametrize("order", ["index", "rank"])
@pytest.mark.parametrize("num_samples", [1, 2, 7, 1000])
def test_backward_equals_naive_onehot_reference_on_the_same_noise(order, num_samples):
    scores = torch.randn(3, 9, generator=_gen(13), dtype=DT).requires_grad_()
    grad_out = torch.randn(3, 4, 9, generator=_gen(14), dtype=DT)
    y = perturbed_topk(scores, 4, num_samples, 0.3, _gen(15), order=order)
    (y * grad_out).sum().backward()
    y_ref, jac = _naive_onehot(scores.detach(), 4, num_samples, 0.3, 15, order)
    true_vjp = torch.einsum("bki,bkie->be", grad_out, jac)  # sum_{k,i} G[k,i] J[k,i,e]
    torch.testing.assert_close(y.detach(), y_ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(scores.grad, true_vjp, rtol=1e-10, atol=1e-12)


# An asymmetric case with k >= 2: non-uniform scores and a non-uniform upstream gradient.
_S = [0.05, 0.02, -0.01, 0.0]
_G = [[1.0, -0.5, 0.3, 0.0], [0.2, 0.8, -1.0, 0.4]]
_SIGMA, _N, _R, _H = 0.05, 1000, 400, 0.005


def _vjp_true(order):
    """Per-row backward estimates of grad_s <G, E[Y(s)]>, shape (R, d)."""
    s = torch.tensor([_S], dtype=DT).repeat(_R, 1).requires_grad_()
    g = torch.tensor(_G, dtype=DT)
    (perturbed_topk(s, 2, _N, _SIGMA, _gen(21), order=order) * g).sum().backward()
    return s.grad


def _vjp_appendix(order):
    """Per-row estimates with the paper appendix's contraction sum_{k,e} J[k,i,e] G[k,e]."""
    s = torch.tensor([_S], dtype=DT).repeat(_R, 1)
    g = torch.tensor(_G, dtype=DT).expand(_R, 2, 4)
    _, jac = _naive_onehot(s, 2, _N, _SIGMA, 21, order)  # (R, k, d, d)
    return torch.einsum("bkde,bke->bd", jac, g)


def _finite_differences(order):
    """Per-row central differences of <G, Y(s)> with common random numbers, shape (R, d)."""
    g = torch.tensor(_G, dtype=DT)
    cols = []
    for i in range(4):
        e = torch.zeros(4, dtype=DT)
        e[i] = _H
        # same seed on both sides: the same noise, so most samples cancel exactly
        plus = perturbed_topk(torch.tensor([_S], dtype=DT).add(e).repeat(_R, 1), 2, _N, _SIGMA,
                              _gen(22), order=order)
        minus = perturbed_topk(torch.tensor([_S], dtype=DT).sub(e).repeat(_R, 1), 2, _N, _SIGMA,
                               _gen(22), order=order)
        cols.append(((plus - minus) * g).sum((1, 2)) / (2 * _H))
    return torch.stack(cols, dim=1)


def _z_scores(estimate_rows, reference_rows):
    m1, se1 = _mean_and_se(estimate_rows)
    m2, se2 = _mean_and_se(reference_rows)
    return (m1 - m2).abs() / torch.sqrt(se1**2 + se2**2)


@pytest.mark.parametrize("order", ["index", "rank"])
def test_backward_matches_finite_differences_of_the_expectation(order):
    z = _z_scores(_vjp_true(order), _finite_differences(order))
    assert float(z.max()) <= Z_TOL, z


def test_appendix_contraction_fails_the_finite_difference_check():
    """The listing in the paper's appendix contracts the wrong index: keep that bug out."""
    fd = _finite_differences("index")
    z_appendix = _z_scores(_vjp_appendix("index"), fd)
    z_true = _z_scores(_vjp_true("index"), fd)
    assert float(z_true.max()) <= Z_TOL
    assert float(z_appendix.max()) > 5 * Z_TOL, z_appendix  # far outside the noise
    # and the error is large in absolute terms, not only in standard errors
    gap = (_vjp_appendix("index").mean(0) - fd.mean(0)).abs().max()
    assert float(gap) > 0.5


def test_rank_order_jacobian_is_symmetric_so_the_orders_differ_in_kind():
    """With rank-ordered rows, Y[j] is the gradient of E[j-th largest], so J[j] is symmetric
    and the appendix contraction agrees with finite differences; this documents why the bug
    needs position-sorted rows to show."""
    z = _z_scores(_vjp_appendix("rank"), _finite_differences("rank"))
    assert float(z.max()) <= Z_TOL, z


def test_backward_keeps_no_onehot_tensor():
    b = d = 64
    k, n = 5, 1000
    saved: list[int] = []

    def pack(t):
        saved.append(t.numel() * t.element_size())
        return t

    scores = torch.randn(b, d, requires_grad=True)
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        y = perturbed_topk(scores, k, n, 0.05, _gen(30))
    onehot_bytes = b * n * k * d * 4
    expected = b * n * k * 8 + b * (n // 2) * d * 4  # int64 indices + half the noise
    assert sum(saved) == expected
    assert sum(saved) < onehot_bytes / 4
    y.sum().backward()
    assert scores.grad is not None and torch.isfinite(scores.grad).all()


def test_gradient_flows_for_float32_and_batch_rows_are_independent():
    scores = torch.randn(4, 6, generator=_gen(31)).requires_grad_()
    g = torch.zeros(4, 2, 6)
    g[1] = torch.randn(2, 6, generator=_gen(32))
    (perturbed_topk(scores, 2, 64, 0.5, _gen(33)) * g).sum().backward()
    assert scores.grad.dtype == torch.float32
    assert torch.all(scores.grad[[0, 2, 3]] == 0) and torch.any(scores.grad[1] != 0)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"k": 0}, "k"),
        ({"k": 6}, "k"),
        ({"k": 2.0}, "k"),
        ({"sigma": 0.0}, "sigma"),
        ({"sigma": -1.0}, "sigma"),
        ({"sigma": float("nan")}, "sigma"),
        ({"num_samples": 0}, "num_samples"),
        ({"order": "value"}, "order"),
    ],
)
def test_invalid_arguments_name_the_argument(kwargs, field):
    args = {"k": 2, "num_samples": 10, "sigma": 0.1} | kwargs
    with pytest.raises(ValueError, match=f"`{field}`"):
        perturbed_topk(torch.zeros(3, 5), **args)
    with pytest.raises(ValueError, match=f"`{field}`"):
        soft_topk(torch.zeros(3, 5), **args)


@pytest.mark.parametrize(
    "scores",
    [
        torch.zeros(5),
        torch.zeros(2, 3, 4),
        torch.zeros(2, 5, dtype=torch.int64),
        torch.tensor([[0.0, float("nan"), 1.0]]),
        torch.tensor([[0.0, float("inf"), 1.0]]),
    ],
)
def test_invalid_scores(scores):
    with pytest.raises(ValueError, match="`scores`"):
        perturbed_topk(scores, 1, 10, 0.1)
