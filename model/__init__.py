"""The retrieval model: encoder, differentiable top-k, loss, checkpoints.

Public surface (re-exported lazily, so ``import model.commands`` stays light and does not
import torch):

- ``model.encoder``: ``EncoderConfig``, ``Encoder``, ``embed_numpy``
- ``model.topk``: ``perturbed_topk``, ``soft_topk``
- ``model.loss``: ``topk_retrieval_loss``
- ``model.checkpoint``: ``save_checkpoint``, ``load_checkpoint``, ``LoadedCheckpoint``,
  ``CheckpointError``, ``content_hash``
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "EncoderConfig": "model.encoder",
    "Encoder": "model.encoder",
    "embed_numpy": "model.encoder",
    "perturbed_topk": "model.topk",
    "soft_topk": "model.topk",
    "topk_retrieval_loss": "model.loss",
    "save_checkpoint": "model.checkpoint",
    "load_checkpoint": "model.checkpoint",
    "LoadedCheckpoint": "model.checkpoint",
    "CheckpointError": "model.checkpoint",
    "content_hash": "model.checkpoint",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'model' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
