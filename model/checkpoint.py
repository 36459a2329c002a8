"""Self-describing encoder checkpoints: config.json + weights.pt + record.json, hashed.

Layout of a checkpoint directory:

- ``config.json``: ``{"format_version", "encoder": EncoderConfig.to_dict(), "content_hash",
  "files": {"weights.pt": sha256, "record.json": sha256}}``;
- ``weights.pt``: the encoder's ``state_dict`` (``torch.save``), loaded with
  ``weights_only=True`` so a checkpoint cannot run code;
- ``record.json``: free-form training record (command, seeds, metrics ...).

``content_hash`` = sha256 over the canonical JSON of the encoder config followed by the bytes
of ``weights.pt``: it identifies the model (what it computes), not its record, so embedding
caches can key on it. The directory is written into a temporary sibling and renamed into
place, so a crash leaves either the old checkpoint or the new one, never a mix.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from cadret.atomic import SHARED, fsync_dir, write_bytes_atomic
from model.encoder import Encoder, EncoderConfig

__all__ = [
    "FORMAT_VERSION",
    "CheckpointError",
    "LoadedCheckpoint",
    "content_hash",
    "load_checkpoint",
    "save_checkpoint",
]

FORMAT_VERSION = 1
CONFIG_FILE, WEIGHTS_FILE, RECORD_FILE = "config.json", "weights.pt", "record.json"


class CheckpointError(ValueError):
    """A checkpoint is missing, damaged, or does not match its configuration; names the file."""


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A loaded checkpoint: the encoder (eval mode) and what describes it."""

    encoder: Encoder
    config: EncoderConfig
    content_hash: str
    record: dict[str, Any]

    @property
    def trained(self) -> bool:
        """Whether the weights were trained: the record's ``trained`` when it says (the
        service's untrained fallback writes false), else whether it counts optimiser steps or
        epochs (``cadret train`` and the trained baselines write them)."""
        if "trained" in self.record:
            return bool(self.record["trained"])
        return any(isinstance(self.record.get(k), int | float) and self.record[k] > 0
                   for k in ("steps", "epochs", "epoch", "step"))


def _canonical_config(config: EncoderConfig) -> bytes:
    return json.dumps(config.to_dict(), sort_keys=True, separators=(",", ":")).encode()


def content_hash(config: EncoderConfig, weights: bytes) -> str:
    """Return the sha256 hex digest identifying a model: canonical config JSON + weights bytes."""
    digest = hashlib.sha256(_canonical_config(config))
    digest.update(weights)
    return digest.hexdigest()


def save_checkpoint(
    directory: str | os.PathLike[str], encoder: Encoder, record: dict[str, Any] | None = None
) -> str:
    """Write ``encoder`` and ``record`` as a checkpoint directory; return its content hash.

    An existing checkpoint at ``directory`` is replaced as a whole.
    """
    if not isinstance(encoder, Encoder):
        raise ValueError(f"`encoder` must be an Encoder, got {type(encoder).__name__}")
    record = {} if record is None else record
    if not isinstance(record, dict):
        raise ValueError(f"`record` must be a dict, got {type(record).__name__}")
    try:
        record_bytes = json.dumps(record, indent=2, sort_keys=True, allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"`record` must be JSON-serialisable (finite numbers): {exc}") from exc

    # contiguous CPU tensors: the bytes do not depend on the device or memory format in use
    state = {k: v.detach().cpu().contiguous() for k, v in encoder.state_dict().items()}
    buffer = io.BytesIO()
    torch.save(state, buffer)
    weights = buffer.getvalue()
    chash = content_hash(encoder.config, weights)
    config_doc = {
        "format_version": FORMAT_VERSION,
        "encoder": encoder.config.to_dict(),
        "content_hash": chash,
        "files": {
            WEIGHTS_FILE: hashlib.sha256(weights).hexdigest(),
            RECORD_FILE: hashlib.sha256(record_bytes).hexdigest(),
        },
    }
    config_bytes = json.dumps(config_doc, indent=2, sort_keys=True).encode()

    target = Path(directory)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        # SHARED: plain-file permissions (umask applies); each write also syncs `tmp`
        write_bytes_atomic(tmp / WEIGHTS_FILE, weights, permissions=SHARED)
        write_bytes_atomic(tmp / RECORD_FILE, record_bytes, permissions=SHARED)
        write_bytes_atomic(tmp / CONFIG_FILE, config_bytes, permissions=SHARED)
        old = None
        if target.exists():
            # a directory cannot be renamed over a non-empty one: move the old one aside first
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
            os.replace(target, old / target.name)
        os.replace(tmp, target)
        fsync_dir(target.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return chash


TRAINING_STATE_FILE = "training_state.pt"


def save_training_state(directory: str | os.PathLike[str], state: dict[str, Any]) -> None:
    """Writes the state ``model.train.train`` resumes from (weights, optimiser, RNGs, batch
    position, memory bank, curves) into a checkpoint directory, atomically."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    write_bytes_atomic(Path(directory) / TRAINING_STATE_FILE, buffer.getvalue(), permissions=SHARED)


def load_training_state(directory: str | os.PathLike[str]) -> dict[str, Any]:
    """Returns the training state saved in a checkpoint directory (``save_training_state``)."""
    path = Path(directory) / TRAINING_STATE_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{directory} holds no {TRAINING_STATE_FILE}: nothing to resume "
                                "(it is written after every validation and at the end of training)")
    # weights_only=False: the state holds numpy RNG state dicts and arrays written by this module
    return torch.load(io.BytesIO(_read(path)), map_location="cpu", weights_only=False)


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing checkpoint file") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read checkpoint file: {exc}") from exc


def _check_digest(path: Path, data: bytes, expected: object) -> None:
    actual = hashlib.sha256(data).hexdigest()
    if actual != expected:
        raise CheckpointError(
            f"{path}: damaged checkpoint file (sha256 {actual[:12]}... does not match the "
            f"{str(expected)[:12]}... recorded in {CONFIG_FILE})"
        )


def load_checkpoint(
    directory: str | os.PathLike[str],
    map_location: str | torch.device | None = None,
    expected_config: EncoderConfig | None = None,
) -> LoadedCheckpoint:
    """Load and verify a checkpoint directory written by :func:`save_checkpoint`.

    Args:
        directory: the checkpoint directory.
        map_location: device for the weights (``torch.load``); default CPU.
        expected_config: when given, a checkpoint with another configuration is an error.

    Raises:
        CheckpointError (a ValueError) naming the file: missing or damaged files, unknown
        format version, or weights that do not fit the configuration.
    """
    root = Path(directory)
    config_path = root / CONFIG_FILE
    try:
        doc = json.loads(_read(config_path))
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{config_path}: damaged checkpoint file (invalid JSON: {exc})") from exc
    if not isinstance(doc, dict):
        raise CheckpointError(f"{config_path}: damaged checkpoint file (not a JSON object)")
    version = doc.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{config_path}: unsupported checkpoint format_version {version!r} "
            f"(this code reads {FORMAT_VERSION})"
        )
    try:
        config = EncoderConfig.from_dict(doc["encoder"])
        files = doc["files"]
        stored_hash = doc["content_hash"]
        files[WEIGHTS_FILE], files[RECORD_FILE]  # noqa: B018 - presence check
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{config_path}: invalid checkpoint config: {exc}") from exc
    if expected_config is not None and config != expected_config:
        raise CheckpointError(
            f"{config_path}: checkpoint from another config: {config} != expected {expected_config}"
        )

    weights_path, record_path = root / WEIGHTS_FILE, root / RECORD_FILE
    weights = _read(weights_path)
    _check_digest(weights_path, weights, files[WEIGHTS_FILE])
    if content_hash(config, weights) != stored_hash:
        raise CheckpointError(
            f"{config_path}: content_hash does not match the config and {WEIGHTS_FILE}"
        )
    record_bytes = _read(record_path)
    _check_digest(record_path, record_bytes, files[RECORD_FILE])
    try:
        record = json.loads(record_bytes)
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{record_path}: damaged checkpoint file ({exc})") from exc

    try:
        state = torch.load(io.BytesIO(weights), map_location=map_location or "cpu",
                           weights_only=True)
    except Exception as exc:  # torch raises several types for bad archives
        raise CheckpointError(f"{weights_path}: cannot load weights: {exc}") from exc
    if not isinstance(state, dict):
        raise CheckpointError(f"{weights_path}: expected a state dict, got {type(state).__name__}")

    encoder = Encoder(config)
    _check_state_matches(encoder, state, weights_path, config)
    encoder.load_state_dict(state)
    if map_location is not None:
        encoder.to(map_location)
    return LoadedCheckpoint(encoder.eval(), config, stored_hash, record)


def _check_state_matches(
    encoder: Encoder, state: dict[str, Any], path: Path, config: EncoderConfig
) -> None:
    """Raise CheckpointError unless ``state`` has exactly the keys and shapes of ``encoder``."""
    expected = {k: tuple(v.shape) for k, v in encoder.state_dict().items()}
    found = {k: tuple(v.shape) for k, v in state.items() if isinstance(v, torch.Tensor)}
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(expected) & set(found) if expected[k] != found[k])
    if missing or unexpected or wrong:
        details = []
        if missing:
            details.append(f"missing keys {missing[:5]}")
        if unexpected:
            details.append(f"unexpected keys {unexpected[:5]}")
        if wrong:
            k = wrong[0]
            details.append(f"{len(wrong)} shape mismatches, e.g. {k}: {found[k]} vs {expected[k]}")
        raise CheckpointError(
            f"{path}: checkpoint from another config: the weights do not fit {config} "
            f"({'; '.join(details)})"
        )
