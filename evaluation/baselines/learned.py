"""The method under evaluation: a trained checkpoint (by default: top-k k=5, combined proxy).

Also the checkpoint check that runs before any work: a checkpoint trained for another grid
size than the benchmark's crops is refused with a clear error.
"""

from __future__ import annotations

import json
from pathlib import Path

from evaluation.baselines.base import MethodResult
from evaluation.baselines.training import embed_and_score

NAME = "ours"


def _find_resolution(config: object) -> int | None:
    """Returns the ``resolution`` of a checkpoint's config.json, at top level or nested."""
    if isinstance(config, dict):
        if "resolution" in config and isinstance(config["resolution"], int):
            return int(config["resolution"])
        for value in config.values():
            found = _find_resolution(value)
            if found is not None:
                return found
    return None


def check_checkpoint(path: Path | str, resolution: int) -> dict:
    """Returns the checkpoint's config.json after checking it matches the benchmark's grid.

    Raises ``ValueError`` naming the checkpoint when it is missing, unreadable, or trained for a
    grid size other than ``resolution``. Reads only the small config file (no weights).
    """
    path = Path(path)
    cfg_path = path / "config.json"
    if not cfg_path.is_file():
        raise ValueError(f"`--checkpoint` {path}: no config.json (not a checkpoint folder)")
    try:
        config = json.loads(cfg_path.read_text())
    except ValueError as exc:
        raise ValueError(f"`--checkpoint` {cfg_path}: unreadable JSON ({exc})") from exc
    found = _find_resolution(config)
    if found is None:
        raise ValueError(f"`--checkpoint` {cfg_path}: no `resolution` in the encoder config")
    if found != resolution:
        raise ValueError(
            f"`--checkpoint` {path} was trained for {found}^3 grids but the benchmark's crops are "
            f"{resolution}^3; use a checkpoint trained at resolution {resolution}"
        )
    return config


def score(benchmark, context) -> MethodResult:
    """Returns the checkpoint's cosine scores of every test query to every CAD."""
    from model.checkpoint import load_checkpoint

    if context.checkpoint is None:
        raise ValueError("method `ours` needs `--checkpoint`")
    loaded = load_checkpoint(context.checkpoint)
    result = embed_and_score(loaded.encoder, benchmark, context)
    record = getattr(loaded, "record", {}) or {}
    result.notes = {
        "checkpoint": str(context.checkpoint),
        "supervision": "weak (proxy similarity only)",
        "record": {k: record[k] for k in ("command", "objective", "epochs", "protocol") if k in record},
    }
    return result
