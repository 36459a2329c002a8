"""Differentiable top-k by perturbed optimizers (METHOD.md section 4).

For one row ``s`` of ``d`` scores, top-k is the linear program over ``k`` one-hot rows
``Y[j] = onehot(index of the j-th largest score)``. Smoothing it with Gaussian noise,

    Y_sigma(s) = E_Z[ topk_onehot(s + sigma Z) ],            Z ~ N(0, I_d),

gives a differentiable operator whose Jacobian is (Gaussian integration by parts)

    J[j, i, e] = dY_sigma[j, i] / ds[e] = E[ topk_onehot(s + sigma Z)[j, i] Z[e] ] / sigma.

The backward pass here is the true vector-Jacobian product ``grad[e] = sum_{j, i} G[j, i]
J[j, i, e]``. The listing in the paper's appendix contracts ``sum_{j, e} J[j, i, e] G[j, e]``
instead, which is a different quantity because ``J[j]`` is not symmetric for position-sorted
indicators; ``tests/model/test_topk.py`` keeps that bug from coming back.

Memory: only the sampled indices (B, n, k) and half of the (antithetic) noise (B, ceil(n/2), d)
are kept for backward, never the (B, n, k, d) one-hot tensor.

Row order (``order=``):
- ``"index"`` (default, as in the paper and the authors' code, "position-sorted"): the k
  selected entries of each sample are sorted by their position in the row, so row ``j`` is
  the indicator of the ``j``-th smallest selected index. These rows are not gradients of any
  function, ``J[j]`` is far from symmetric (about 0.5 relative asymmetry on small cases),
  and the appendix's contraction is wrong for them.
- ``"rank"``: row ``j`` is the indicator of the ``j``-th largest perturbed score. Then
  ``Y[j] = grad_s E[j-th largest of s + sigma Z]``, so ``J[j]`` is a Hessian and symmetric in
  expectation: the appendix contraction would be unbiased there. Offered because it makes
  "the k-th retrieval is pushed towards the k-th most similar target" literal.
The two orders coincide for k = 1.
"""

from __future__ import annotations

import math

import torch

__all__ = ["ORDERS", "perturbed_topk", "soft_topk"]

ORDERS = ("index", "rank")


def _validate(scores: torch.Tensor, k: int, num_samples: int, sigma: float, order: str) -> None:
    """Raise ValueError naming the argument when an input of the top-k operator is invalid."""
    if order not in ORDERS:
        raise ValueError(f"Argument `order` must be one of {ORDERS}, got {order!r}")
    if not isinstance(scores, torch.Tensor):
        raise ValueError(f"Argument `scores` must be a torch.Tensor, got {type(scores).__name__}")
    if scores.dim() != 2:
        raise ValueError(
            f"Argument `scores` must be 2-D (B, d), got shape {tuple(scores.shape)}"
        )
    if not scores.is_floating_point():
        raise ValueError(f"Argument `scores` must be floating point, got dtype {scores.dtype}")
    d = scores.shape[1]
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= d:
        raise ValueError(f"Argument `k` must be an int in [1, d={d}], got {k!r}")
    if isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"Argument `num_samples` must be an int >= 1, got {num_samples!r}")
    if (
        isinstance(sigma, bool)
        or not isinstance(sigma, int | float)
        or not math.isfinite(sigma)
        or sigma <= 0
    ):
        raise ValueError(f"Argument `sigma` must be a finite number > 0, got {sigma!r}")
    if scores.numel() and not bool(torch.isfinite(scores.detach()).all()):
        raise ValueError("Argument `scores` contains non-finite values (nan or inf)")


def antithetic_noise(
    batch: int,
    num_samples: int,
    dim: int,
    *,
    generator: torch.Generator | None,
    dtype: torch.dtype,
    device: torch.device,
) -> torch.Tensor:
    """Return the first half of antithetic standard-normal noise, shape (B, ceil(n/2), d).

    The full noise of ``num_samples`` draws is ``cat([half, -half], dim=1)[:, :n]``: the
    pairs (Z, -Z) cancel the odd part of the estimator's error, halving gradient variance at
    no cost. The noise is drawn on the generator's device (so a seeded CPU generator gives the
    same numbers whatever the device of the scores) and moved to ``device``.
    """
    half = (num_samples + 1) // 2
    gen_device = generator.device if generator is not None else device
    z = torch.randn(
        (batch, half, dim), generator=generator, dtype=dtype, device=gen_device
    )
    return z.to(device)


def _sample_topk(
    scores: torch.Tensor,
    k: int,
    num_samples: int,
    sigma: float,
    generator: torch.Generator | None,
    order: str,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sample perturbed top-k indices; return (indicators (B,k,d), indices (B,n,k), half noise)."""
    b, d = scores.shape
    half = antithetic_noise(
        b, num_samples, d, generator=generator, dtype=scores.dtype, device=scores.device
    )  # (B, h, d)
    noise = torch.cat([half, -half], dim=1)[:, :num_samples]  # (B, n, d)
    perturbed = scores.detach().unsqueeze(1) + sigma * noise  # (B, n, d)
    if order == "rank":
        # column j of the indices is the j-th largest perturbed score
        indices = perturbed.topk(k, dim=-1, largest=True, sorted=True).indices  # (B, n, k)
    else:
        # position-sorted: column j is the j-th smallest selected index
        indices = perturbed.topk(k, dim=-1, largest=True, sorted=False).indices
        indices = indices.sort(dim=-1).values  # (B, n, k)
    counts = torch.zeros((b, k, d), dtype=scores.dtype, device=scores.device)
    ones = torch.ones((b, k, num_samples), dtype=scores.dtype, device=scores.device)
    counts.scatter_add_(2, indices.transpose(1, 2), ones)  # (B, k, d)
    return counts / num_samples, indices, half


class _PerturbedTopK(torch.autograd.Function):
    """Monte-Carlo perturbed top-k with the true vector-Jacobian product in backward."""

    @staticmethod
    def forward(ctx, scores, k, num_samples, sigma, generator, order):  # type: ignore[override]
        indicators, indices, half = _sample_topk(scores, k, num_samples, sigma, generator, order)
        ctx.save_for_backward(indices, half)
        ctx.sigma = sigma
        ctx.num_samples = num_samples
        return indicators

    @staticmethod
    def backward(ctx, grad_output):  # type: ignore[override]
        indices, half = ctx.saved_tensors  # (B, n, k), (B, h, d)
        n, sigma = ctx.num_samples, ctx.sigma
        h = half.shape[1]
        # G[b, j, idx[b, s, j]]: the upstream gradient at each sample's selected entries
        picked = torch.gather(grad_output, 2, indices.transpose(1, 2))  # (B, k, n)
        weight = picked.sum(dim=1)  # (B, n): sum_j G[b, j, idx[b, s, j]]
        # samples h.. are the antithetic copies -Z of the first n - h samples
        w_pos = weight[:, :h]  # (B, h)
        w_neg = torch.zeros_like(w_pos)
        w_neg[:, : n - h] = weight[:, h:]
        grad = torch.bmm((w_pos - w_neg).unsqueeze(1), half).squeeze(1)  # (B, d)
        return grad / (n * sigma), None, None, None, None, None


def perturbed_topk(
    scores: torch.Tensor,
    k: int,
    num_samples: int = 1000,
    sigma: float = 0.05,
    generator: torch.Generator | None = None,
    *,
    order: str = "index",
) -> torch.Tensor:
    """Return the perturbed (smoothed) top-k indicators of each row, shape (B, k, d).

    Args:
        scores: (B, d) floating tensor of finite scores, one row per query.
        k: number of selected entries, 1 <= k <= d.
        num_samples: Monte-Carlo samples n per row (antithetic pairs Z, -Z).
        sigma: standard deviation of the Gaussian perturbation, > 0.
        generator: optional seeded ``torch.Generator``; the noise is drawn on its device.
        order: ``"index"`` (paper: the k selected entries sorted by position) or ``"rank"``
            (row j = the j-th largest); see the module docstring.

    Returns:
        (B, k, d) tensor; row j of query b is the frequency with which each entry is the
        j-th selected entry of ``scores[b] + sigma Z`` (in the chosen order), so each of the
        k rows sums to 1.
        Differentiable w.r.t. ``scores`` with the true vector-Jacobian product.
    """
    _validate(scores, k, num_samples, sigma, order)
    return _PerturbedTopK.apply(scores, k, num_samples, float(sigma), generator, order)


def soft_topk(
    scores: torch.Tensor,
    k: int,
    *,
    sigma: float = 0.05 / 200,
    num_samples: int = 1000,
    generator: torch.Generator | None = None,
    order: str = "index",
) -> torch.Tensor:
    """Return the perturbed top-k indicators (B, k, d) without gradient (for loss targets).

    Same estimator and row order as :func:`perturbed_topk`; the default ``sigma`` is the
    authors' target value 0.05 / 200, which makes it a slightly softened hard top-k.
    The keyword-only arguments avoid mixing up the order of ``sigma`` and ``num_samples``.
    """
    _validate(scores, k, num_samples, sigma, order)
    with torch.no_grad():
        indicators, _, _ = _sample_topk(scores, k, num_samples, float(sigma), generator, order)
    return indicators
