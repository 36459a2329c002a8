"""The weakly-supervised top-k retrieval loss of METHOD.md section 5.1."""

from __future__ import annotations

import torch

from model.topk import perturbed_topk, soft_topk

__all__ = ["topk_retrieval_loss"]


def topk_retrieval_loss(
    scan_emb: torch.Tensor,
    cad_emb: torch.Tensor,
    proxy: torch.Tensor,
    k: int = 5,
    sigma: float = 0.05,
    num_samples: int = 1000,
    target_sigma: float = 0.05 / 200,
    generator: torch.Generator | None = None,
    *,
    order: str = "index",
) -> torch.Tensor:
    """Return the scalar loss -1/(N k) sum_{i,j,c} Y[i,j,c] * P_hat[i,j,c].

    With ``S = scan_emb @ cad_emb.T`` (N, M), ``Y = perturbed_topk(S)`` (N, k, M) is the
    differentiable retrieval and ``P_hat = soft_topk(P) * P`` (N, k, M) the target: the j-th
    retrieval is rewarded by the proxy similarity of the j-th proxy choice when the two
    coincide. P is not normalised (the authors found that works better).

    Args:
        scan_emb: (N, E) scan embeddings (L2-normalised by the encoder).
        cad_emb: (M, E) CAD embeddings of the same batch.
        proxy: (N, M) proxy similarity P of the same pairs; no gradient flows into it.
        k: retrievals per scan, 1 <= k <= M.
        sigma, num_samples: perturbation of the differentiable top-k of S.
        target_sigma: perturbation of the forward-only top-k of P (authors: 0.05 / 200).
        generator: optional seeded generator shared by both samplers.
        order: row order of both top-k operators (see ``model.topk``).
    """
    for name, t in (("scan_emb", scan_emb), ("cad_emb", cad_emb), ("proxy", proxy)):
        if not isinstance(t, torch.Tensor) or t.dim() != 2 or not t.is_floating_point():
            raise ValueError(f"`{name}` must be a 2-D floating tensor, got {_describe(t)}")
    n, e = scan_emb.shape
    m = cad_emb.shape[0]
    if cad_emb.shape[1] != e:
        raise ValueError(
            f"`cad_emb` must have the embedding size of `scan_emb` ({e}), got {cad_emb.shape[1]}"
        )
    if proxy.shape != (n, m):
        raise ValueError(f"`proxy` must have shape (N={n}, M={m}), got {tuple(proxy.shape)}")
    if not bool(torch.isfinite(proxy).all()):
        raise ValueError("`proxy` contains non-finite values (nan or inf)")

    scores = scan_emb @ cad_emb.T  # (N, M)
    y = perturbed_topk(scores, k, num_samples, sigma, generator, order=order)  # (N, k, M)
    target = proxy.detach().to(y.dtype)
    p_hat = soft_topk(
        target, k, sigma=target_sigma, num_samples=num_samples, generator=generator, order=order
    ) * target.unsqueeze(1)  # (N, k, M)
    return -(y * p_hat).sum() / (n * k)


def _describe(t: object) -> str:
    if isinstance(t, torch.Tensor):
        return f"shape {tuple(t.shape)} dtype {t.dtype}"
    return type(t).__name__
