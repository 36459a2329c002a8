"""Embedding cache: one CAD embedding keyed by checkpoint content hash + voxel key.

Entries live in ``<root>/<checkpoint_hash[:32]>/<voxel_key[:2]>/<voxel_key>.npy``; a new
checkpoint gets a new folder, so changing the model never serves stale embeddings and
switching back to an old checkpoint re-embeds nothing. Embeddings computed in half precision
(the encoder on CUDA) live apart, in ``<checkpoint_hash[:32]>-fp16``: they differ from the
float32 ones in the last digits, and a CPU build must stay bit for bit the CPU build.
"""

from __future__ import annotations

import io
import threading
from pathlib import Path

import numpy as np

from cadret.atomic import write_bytes_atomic


class EmbeddingCache:
    """On-disk embedding cache for one checkpoint; counters ``hits`` and ``misses``."""

    def __init__(self, root: Path | str, checkpoint_hash: str, precision: str = "fp32") -> None:
        if not checkpoint_hash:
            raise ValueError("`checkpoint_hash` must be a non-empty string")
        if precision not in ("fp32", "fp16"):
            raise ValueError(f"`precision` must be fp32 or fp16, got {precision!r}")
        self.root = Path(root) / (checkpoint_hash[:32] + ("" if precision == "fp32" else "-fp16"))
        self.checkpoint_hash = checkpoint_hash
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def path(self, voxel_key: str) -> Path:
        """Returns the file of one entry."""
        return self.root / voxel_key[:2] / f"{voxel_key}.npy"

    def get(self, voxel_key: str, dimension: int | None = None) -> np.ndarray | None:
        """Returns the cached (E,) float32 embedding, or None when absent/unreadable/wrong size."""
        try:
            vec = np.load(self.path(voxel_key), allow_pickle=False)
        except (OSError, ValueError, EOFError):
            vec = None
        ok = (
            vec is not None
            and vec.ndim == 1
            and (dimension is None or vec.shape[0] == dimension)
            and bool(np.all(np.isfinite(vec)))
        )
        with self._lock:
            if ok:
                self.hits += 1
            else:
                self.misses += 1
        return vec.astype(np.float32) if ok else None

    def put(self, voxel_key: str, embedding: np.ndarray) -> None:
        """Stores one (E,) embedding atomically."""
        buf = io.BytesIO()
        np.save(buf, np.asarray(embedding, dtype=np.float32).reshape(-1))
        write_bytes_atomic(self.path(voxel_key), buf.getvalue())
