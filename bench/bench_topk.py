"""Perturbed top-k forward+backward: ours (indices + noise) vs a naive one-hot implementation.

Usage: nice .venv/bin/python bench/bench_topk.py [--threads 2] [--rounds 7]

Shape b = d = 64, k = 5, n = 1000 (a training batch). Prints the median time of forward +
backward and the bytes each implementation keeps for backward (measured with
``saved_tensors_hooks``): the memory a training step holds between forward and backward.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from model.topk import antithetic_noise, perturbed_topk  # noqa: E402

B = D = 64
K, N, SIGMA = 5, 1000, 0.05


class NaiveOneHot(torch.autograd.Function):
    """Reference that materialises the (B, n, k, d) one-hot (true VJP, same noise)."""

    @staticmethod
    def forward(ctx, scores, generator):
        half = antithetic_noise(B, N, D, generator=generator, dtype=scores.dtype,
                                device=scores.device)
        noise = torch.cat([half, -half], 1)[:, :N]
        idx = (scores.unsqueeze(1) + SIGMA * noise).topk(K, -1).indices.sort(-1).values
        onehot = torch.nn.functional.one_hot(idx, D).to(scores.dtype)  # (B, n, k, d)
        ctx.save_for_backward(onehot, noise)
        return onehot.mean(1)

    @staticmethod
    def backward(ctx, grad):
        onehot, noise = ctx.saved_tensors
        weight = torch.einsum("bnki,bki->bn", onehot, grad)
        return torch.einsum("bn,bne->be", weight, noise) / (N * SIGMA), None


IMPLS = {
    "ours": lambda s, g: perturbed_topk(s, K, N, SIGMA, g),
    "naive one-hot": NaiveOneHot.apply,
}


def step(name: str, seed: int = 0) -> torch.Tensor:
    scores = torch.randn(B, D, generator=torch.Generator().manual_seed(1)).requires_grad_()
    grad = torch.randn(B, K, D, generator=torch.Generator().manual_seed(2))
    (IMPLS[name](scores, torch.Generator().manual_seed(seed)) * grad).sum().backward()
    return scores.grad


def saved_bytes(name: str) -> int:
    sizes: list[int] = []

    def pack(t):
        sizes.append(t.numel() * t.element_size())
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        scores = torch.randn(B, D).requires_grad_()
        IMPLS[name](scores, torch.Generator().manual_seed(0))
    return sum(sizes)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.testing.assert_close(step("ours"), step("naive one-hot"))  # same noise, same VJP
    times = {name: [] for name in IMPLS}
    for name in IMPLS:
        step(name)
    for _ in range(args.rounds):
        for name in IMPLS:
            start = time.perf_counter()
            step(name)
            times[name].append(time.perf_counter() - start)
    print(f"b = d = {B}, k = {K}, n = {N}; torch {torch.__version__}, threads {args.threads}, "
          f"rounds {args.rounds}")
    print(f"{'impl':<15}{'fwd+bwd ms':>12}{'saved for backward MiB':>24}")
    med = {}
    for name in IMPLS:
        med[name] = statistics.median(times[name]) * 1000
        print(f"{name:<15}{med[name]:>12.1f}{saved_bytes(name) / 2**20:>24.1f}")
    print(f"speed-up ours vs naive: {med['naive one-hot'] / med['ours']:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
