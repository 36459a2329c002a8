"""Parsing a /retrieve body: RetrieveRequest (tagged unions) against ValidRequestFastPath.

Usage: nice .venv/bin/python bench/bench_request_parse.py [--rounds 7]

Prints, per body kind, the median microseconds of ``model_validate_json`` with each model,
interleaved round by round, and their ratio; checks that both give the same request. Bodies:
one bit-packed voxel object, eight of them, one sparse and one dense 32^3 grid, 100k points
as a JSON list and as float32 base64 (with a yaw box).
"""

from __future__ import annotations

import argparse
import base64
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from service.schemas import RetrieveRequest, ValidRequestFastPath  # noqa: E402


def bodies() -> dict[str, bytes]:
    rng = np.random.default_rng(0)
    grid = rng.random((32, 32, 32)) < 0.1
    packed = {"voxels": {"packed": base64.b64encode(np.packbits(grid)).decode()}, "scale": [0.5, 0.7, 0.5]}
    pts = (rng.random((100_000, 3)) - 0.5).round(5)
    box = {"center": [0.0, 0.0, 0.0], "extents": [1.0, 1.0, 1.0], "rotation": {"yaw": 0.4, "up": "z"}}
    out = {
        "1 packed voxel object": {"objects": [packed], "top_k": 5},
        "8 packed voxel objects": {"objects": [packed] * 8, "top_k": 5},
        "1 sparse grid": {"objects": [{"voxels": {"indices": np.argwhere(grid).tolist()}, "scale": [1, 1, 1]}]},
        "1 dense grid": {"objects": [{"voxels": {"dense": grid.astype(int).tolist()}, "scale": [1, 1, 1]}]},
        "100k points, JSON list": {"objects": [{"points": pts.tolist(), "box": box}]},
        "100k points, base64": {"objects": [{"points": {"base64": base64.b64encode(
            pts.astype("<f4").tobytes()).decode()}, "box": box}]},
    }
    return {name: json.dumps(body).encode() for name, body in out.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    models = {"RetrieveRequest": RetrieveRequest, "ValidRequestFastPath": ValidRequestFastPath}
    print(f"median us per parse over {args.rounds} rounds")
    print(f"{'body':<26}{'bytes':>10}" + "".join(f"{m:>22}" for m in models) + f"{'ratio':>8}")
    for name, raw in bodies().items():
        tagged, fast = (m.model_validate_json(raw) for m in models.values())
        if tagged.model_dump() != fast.model_dump():
            raise SystemExit(f"{name}: the two models parse differently")
        reps = 3 if len(raw) > 100_000 else 300  # parses per round
        times: dict[str, list[float]] = {m: [] for m in models}
        for _ in range(args.rounds):
            for label, model in models.items():
                start = time.perf_counter()
                for _ in range(reps):
                    model.model_validate_json(raw)
                times[label].append((time.perf_counter() - start) / reps)
        us = {m: 1e6 * statistics.median(ts) for m, ts in times.items()}
        print(f"{name:<26}{len(raw):>10,}" + "".join(f"{us[m]:>22,.0f}" for m in models)
              + f"{us['RetrieveRequest'] / us['ValidRequestFastPath']:>7.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
