"""Tests of the top-k retrieval loss (METHOD.md 5.1): hand-computed value and descent direction."""

from __future__ import annotations

import pytest
import torch

from model.loss import topk_retrieval_loss

DT = torch.float64


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# S = scan @ I = the scan rows themselves
_SCAN = [[0.9, 0.1, 0.5], [0.2, 0.8, 0.3]]
_PROXY = [[0.7, 0.2, 0.6], [0.5, 0.1, 0.9]]


@pytest.mark.parametrize(
    "order,expected",
    [
        # index order: row 0 retrieves {0, 2} -> [0, 2], targets [0, 2]: P 0.7 + 0.6;
        # row 1 retrieves {1, 2} -> [1, 2], targets {0, 2} -> [0, 2]: only slot 2 agrees, 0.9
        ("index", -(0.7 + 0.6 + 0.9) / (2 * 2)),
        # rank order: row 0 ranks [0, 2] vs [0, 2]: 1.3; row 1 ranks [1, 2] vs [2, 0]: nothing
        ("rank", -(0.7 + 0.6) / (2 * 2)),
    ],
)
def test_loss_equals_the_hand_computed_value_as_sigma_vanishes(order, expected):
    loss = topk_retrieval_loss(
        torch.tensor(_SCAN, dtype=DT),
        torch.eye(3, dtype=DT),
        torch.tensor(_PROXY, dtype=DT),
        k=2,
        sigma=1e-7,
        num_samples=20,
        target_sigma=1e-9,
        generator=_gen(0),
        order=order,
    )
    assert loss.dim() == 0
    assert float(loss) == pytest.approx(expected, abs=1e-12)


def _rank_of_best(scan: torch.Tensor, cad: torch.Tensor, proxy: torch.Tensor) -> torch.Tensor:
    """Rank (0 = first) of each scan's proxy-best CAD under the embedding scores, shape (N,)."""
    scores = scan @ cad.T  # (N, M)
    best = proxy.argmax(1)
    return (scores > scores.gather(1, best[:, None])).sum(1).to(DT)


@pytest.mark.parametrize("k", [1, 5])
@pytest.mark.parametrize("order", ["index", "rank"])
def test_one_descent_step_raises_the_proxy_best_cads(k, order):
    """Free scores (cad_emb = identity, so S = scan_emb) within the noise scale: one small
    gradient step lowers the expected loss and moves the proxy-best CADs up the ranking."""
    n = m = 32
    g = _gen(1)
    scores0 = 0.1 * torch.rand(n, m, generator=g, dtype=DT)
    proxy = torch.rand(n, m, generator=g, dtype=DT)
    eye = torch.eye(m, dtype=DT)
    scores = scores0.clone().requires_grad_()
    topk_retrieval_loss(scores, eye, proxy, k=k, num_samples=1000, generator=_gen(2),
                        order=order).backward()
    step = scores.grad * (0.03 / scores.grad.abs().max())
    scores1 = scores0 - step

    def expected_loss(s):  # common random numbers: the same seed on both sides
        return float(topk_retrieval_loss(s, eye, proxy, k=k, num_samples=4000,
                                         generator=_gen(3), order=order))

    l0, l1 = expected_loss(scores0), expected_loss(scores1)
    assert l1 < l0 - 0.2 * abs(l0)  # measured: 27-85% lower
    assert float(_rank_of_best(scores1, eye, proxy).mean()) < float(
        _rank_of_best(scores0, eye, proxy).mean()) - 1.5  # measured: 2.3-2.5 places
    # the proxy's own top-k CADs gain score relative to the others in most rows
    in_topk = torch.zeros(n, m, dtype=torch.bool).scatter_(1, proxy.topk(k, dim=1).indices, True)
    gain = -step
    rel = gain.masked_fill(~in_topk, 0).sum(1) / k - gain.masked_fill(in_topk, 0).sum(1) / (m - k)
    assert float((rel > 0).to(DT).mean()) >= 0.8


def test_training_free_embeddings_raises_top1_agreement_with_the_proxy():
    n, m, e = 24, 24, 8
    g = _gen(4)
    scan = torch.nn.functional.normalize(torch.randn(n, e, generator=g, dtype=DT), dim=1)
    cad = torch.nn.functional.normalize(torch.randn(m, e, generator=g, dtype=DT), dim=1)
    proxy = torch.rand(n, m, generator=g, dtype=DT)
    scan.requires_grad_()
    cad.requires_grad_()
    before = _rank_of_best(scan.detach(), cad.detach(), proxy)
    opt = torch.optim.Adam([scan, cad], lr=0.01)
    losses = []
    for step in range(30):
        loss = topk_retrieval_loss(scan, cad, proxy, k=1, sigma=0.2, num_samples=200,
                                   generator=_gen(100 + step))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    after = _rank_of_best(scan.detach(), cad.detach(), proxy)
    assert float((after == 0).to(DT).mean()) >= float((before == 0).to(DT).mean()) + 0.2
    assert float(after.mean()) < float(before.mean())
    assert sum(losses[-5:]) < sum(losses[:5])


def test_no_gradient_reaches_the_proxy():
    scan = torch.randn(4, 3, requires_grad=True)
    cad = torch.randn(5, 3, requires_grad=True)
    proxy = torch.rand(4, 5, requires_grad=True)
    topk_retrieval_loss(scan, cad, proxy, k=2, num_samples=16, generator=_gen(2)).backward()
    assert proxy.grad is None
    assert scan.grad is not None and cad.grad is not None


def test_seeded_loss_is_reproducible():
    scan, cad, proxy = torch.randn(6, 4), torch.randn(7, 4), torch.rand(6, 7)
    a = topk_retrieval_loss(scan, cad, proxy, k=3, sigma=0.5, num_samples=50, generator=_gen(3))
    b = topk_retrieval_loss(scan, cad, proxy, k=3, sigma=0.5, num_samples=50, generator=_gen(3))
    assert torch.equal(a, b)


@pytest.mark.parametrize(
    "scan,cad,proxy,match",
    [
        (torch.zeros(4), torch.zeros(5, 3), torch.zeros(4, 5), "scan_emb"),
        (torch.zeros(4, 3), torch.zeros(5, 2), torch.zeros(4, 5), "cad_emb"),
        (torch.zeros(4, 3), torch.zeros(5, 3), torch.zeros(5, 4), "proxy"),
        (torch.zeros(4, 3), torch.zeros(5, 3), torch.full((4, 5), float("nan")), "non-finite"),
        (torch.zeros(4, 3), torch.zeros(5, 3, dtype=torch.int64), torch.zeros(4, 5), "cad_emb"),
    ],
)
def test_bad_input(scan, cad, proxy, match):
    with pytest.raises(ValueError, match=match):
        topk_retrieval_loss(scan, cad, proxy, k=2, num_samples=4)


def test_k_larger_than_the_batch_names_k():
    with pytest.raises(ValueError, match="`k`"):
        topk_retrieval_loss(torch.zeros(4, 3), torch.zeros(3, 3), torch.zeros(4, 3), k=5)
