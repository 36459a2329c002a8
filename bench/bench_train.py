"""Training step time (batch 64 scans + 64 CADs, top-k loss k=5, n=1000) per encoder arch.

    nice .venv/bin/python bench/bench_train.py --threads 2

Prints the median seconds of a full step (forward of 2B grids, loss, backward, Adam) and its
parts, for the "fast" and "paper" architectures, on random grids of realistic density, plus
the epochs that fit a CPU budget for a given number of training scans.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--num-samples", type=int, default=1000)
    ap.add_argument("--train-scans", type=int, default=10000)
    ap.add_argument("--budget-min", type=float, default=40.0)
    ap.add_argument("--archs", nargs="+", default=["fast", "paper"])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from model.encoder import Encoder, EncoderConfig
    from model.loss import topk_retrieval_loss
    from model.train import shift_grids

    rng = np.random.default_rng(0)
    b = args.batch
    grids = torch.from_numpy(rng.random((2 * b, 32, 32, 32)) < 0.12).float()
    scale = torch.from_numpy(rng.random((2 * b, 3)).astype(np.float32))
    proxy = torch.from_numpy(rng.random((b, b)).astype(np.float32))
    for arch in args.archs:
        torch.manual_seed(0)
        enc = Encoder(EncoderConfig(arch)).train()
        opt = torch.optim.Adam(enc.parameters(), lr=3e-4)
        gen = torch.Generator().manual_seed(0)
        parts = {"forward": [], "loss": [], "backward+adam": [], "step": []}
        for i in range(args.steps + 1):
            t0 = time.perf_counter()
            emb = enc(shift_grids(grids, (1, -1, 0)), scale)
            t1 = time.perf_counter()
            loss = topk_retrieval_loss(emb[:b], emb[b:], proxy, k=5, num_samples=args.num_samples,
                                       generator=gen)
            t2 = time.perf_counter()
            opt.zero_grad()
            loss.backward()
            opt.step()
            t3 = time.perf_counter()
            if i:  # the first step warms up allocators
                for k, v in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t3 - t0), strict=True):
                    parts[k].append(v)
        med = {k: statistics.median(v) for k, v in parts.items()}
        steps_per_epoch = args.train_scans // b
        epochs = args.budget_min * 60 / (med["step"] * steps_per_epoch)
        print(f"{arch}: step {med['step']:.2f} s (forward {med['forward']:.2f}, loss {med['loss']:.2f}, "
              f"backward+adam {med['backward+adam']:.2f}); {b * 2 / med['step']:.0f} objects/s trained; "
              f"{args.train_scans} scans -> {steps_per_epoch} steps/epoch, "
              f"{epochs:.1f} epochs in {args.budget_min:.0f} min")


if __name__ == "__main__":
    main()
