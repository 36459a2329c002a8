"""Encoder throughput (objects/s) at batch 1 and 64 on a fixed number of CPU threads.

Usage: nice .venv/bin/python bench/bench_encoder.py [--threads 2] [--rounds 7]
       nice .venv/bin/python bench/bench_encoder.py --serving [--threads 1] [--rounds 7]

Prints, per architecture, the parameter count and the median (and best) objects/s of an
eval-mode, no-grad forward pass on random 32^3 grids, including the bool -> float conversion
that ``embed_numpy`` does. Architectures are timed interleaved, round by round, so a busy
shared machine slows them alike and the ratio stays meaningful.

``--serving`` times the shipped checkpoint's three forms through ``embed_numpy`` at batches
1, 2, 4, 8, 16 and 64 instead: eager, frozen (``FrozenEncoder(optimize=False)``) and frozen
+ ``optimize_for_inference`` (the float32 service encoder), and on a CPU with native bfloat16
the bfloat16 graph (what ``CADRET_QUERY_PRECISION=auto`` serves there), interleaved the same
way, and prints the median microseconds per object and the ratios per batch. The service
runs 1 torch thread per process (``--threads 1``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from model.encoder import Encoder, EncoderConfig  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--archs", nargs="+", default=["paper", "fast"])
    parser.add_argument("--serving", action="store_true",
                        help="time the shipped checkpoint eager / frozen / frozen + optimised per batch size")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.serving:
        return serving(args.rounds)
    rng = np.random.default_rng(0)
    grids = rng.random((64, 32, 32, 32)) > 0.8
    scale = torch.from_numpy(rng.random((64, 3)).astype(np.float32))

    encoders = {}
    for arch in args.archs:
        torch.manual_seed(0)
        encoders[arch] = Encoder(EncoderConfig(arch)).eval()

    def forward(enc: Encoder, batch: int) -> None:
        occ = torch.from_numpy(grids[:batch]).float()
        enc(occ, scale[:batch])

    # batch 1 is timed over 16 objects per round to get above timer resolution
    per_round = {1: 16, 64: 64}
    times: dict[tuple[str, int], list[float]] = {(a, b): [] for a in encoders for b in per_round}
    with torch.inference_mode():
        for enc in encoders.values():  # warm-up: oneDNN primitive creation
            forward(enc, 1)
            forward(enc, 64)
        for _ in range(args.rounds):
            for arch, enc in encoders.items():
                for batch, objects in per_round.items():
                    start = time.perf_counter()
                    for _ in range(objects // batch):
                        forward(enc, batch)
                    times[(arch, batch)].append((time.perf_counter() - start) / objects)

    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, rounds {args.rounds}")
    print(f"{'arch':<8}{'params':>12}{'batch':>7}{'median obj/s':>15}{'best obj/s':>12}")
    median = {}
    for (arch, batch), ts in times.items():
        median[(arch, batch)] = 1.0 / statistics.median(ts)
        print(f"{arch:<8}{encoders[arch].num_parameters():>12,}{batch:>7}"
              f"{median[(arch, batch)]:>15.0f}{1.0 / min(ts):>12.0f}")
    if "paper" in encoders and "fast" in encoders:
        for batch in per_round:
            ratio = median[("fast", batch)] / median[("paper", batch)]
            print(f"fast / paper at batch {batch}: {ratio:.1f}x")
    return 0


def serving(rounds: int) -> int:
    """The --serving comparison: median us per object of each serving form, per batch size."""
    from model.checkpoint import load_checkpoint
    from model.encoder import FrozenEncoder, cpu_bfloat16_supported, embed_numpy
    from service.defaults import resolve_checkpoint
    from service.settings import Settings

    eager = load_checkpoint(resolve_checkpoint(Settings())).encoder.eval()
    forms = {"eager": eager, "frozen": FrozenEncoder(eager, optimize=False),
             "frozen+optimised": FrozenEncoder(eager)}
    if cpu_bfloat16_supported():  # the query encoder of CADRET_QUERY_PRECISION=auto on such CPUs
        forms["bfloat16"] = FrozenEncoder(eager, bfloat16=True)
    rng = np.random.default_rng(0)
    grids = rng.random((64, 32, 32, 32)) < 0.08  # ~ the occupancy of a CAD's surface grid
    scale = np.full((64, 3), 3 ** -0.5, dtype=np.float32)
    batches = (1, 2, 4, 8, 16, 64)
    times: dict[tuple[str, int], list[float]] = {(f, b): [] for f in forms for b in batches}
    for enc in forms.values():  # warm-up: oneDNN primitive creation, the graph's profiling runs
        for batch in batches:
            embed_numpy(enc, grids[:batch], scale[:batch], device="cpu")
    for _ in range(rounds):
        for batch in batches:
            for name, enc in forms.items():
                calls = max(1, 64 // batch)  # 64 objects per measurement
                start = time.perf_counter()
                for _ in range(calls):
                    embed_numpy(enc, grids[:batch], scale[:batch], device="cpu")
                times[(name, batch)].append((time.perf_counter() - start) / (calls * batch))
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, rounds {rounds}, "
          f"shipped checkpoint ({eager.config.arch}); median us per object")
    bf16 = "bfloat16" in forms
    print(f"{'batch':>6}" + "".join(f"{name:>18}" for name in forms) + f"{'frozen / optimised':>20}"
          + (f"{'optimised / bfloat16':>22}" if bf16 else ""))
    for batch in batches:
        us = {name: 1e6 * statistics.median(times[(name, batch)]) for name in forms}
        print(f"{batch:>6}" + "".join(f"{us[name]:>18.0f}" for name in forms)
              + f"{us['frozen'] / us['frozen+optimised']:>19.2f}x"
              + (f"{us['frozen+optimised'] / us['bfloat16']:>21.2f}x" if bf16 else ""))
    # embed_numpy's input conversion: the bool grids read as uint8 (the same bytes)
    conversions = {"bool": lambda g: torch.from_numpy(g).to(torch.float32),
                   "uint8": lambda g: torch.from_numpy(g.view(np.uint8)).to(torch.float32)}
    for batch in (8, 64):
        us = {}
        for name, convert in conversions.items():
            ts = []
            for _ in range(max(20, 16 * rounds)):
                start = time.perf_counter()
                convert(grids[:batch])
                ts.append(time.perf_counter() - start)
            us[name] = 1e6 * statistics.median(ts)
        print(f"input conversion of {batch} grids to float32: from bool {us['bool']:.0f} us, "
              f"from uint8 {us['uint8']:.0f} us ({us['bool'] / us['uint8']:.1f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
