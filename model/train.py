"""Weakly-supervised training of the encoder (METHOD.md 5.1).

Each step draws B random training scans; each brings its proxy top-1 CAD over the whole
database (argmax of its P row); the B x B in-batch P is the only training signal. One random
shift of -2..2 voxels per axis is applied to every grid of the batch (scans and CADs alike,
zero-filled, so the pair stays aligned). Scans and CADs go through the encoder in one forward
pass (siamese weights, shared BatchNorm statistics). Adam at a constant learning rate.

The entry point ``train`` accepts the training crops only as ``model.data.TrainingScans``, a
type with no field for CAD ids; ground truth enters only through the optional
``ValidationSet`` used for periodic metrics, never for batches.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import torch

from model.data import CadDatabase, TrainingScans, ValidationSet
from model.encoder import Encoder, EncoderConfig, embed_numpy
from model.objectives import Batch, ListwiseObjective, Objective, TopKObjective, make_objective
from model.proxy.similarity import SOURCES
from model.ranking import random_baseline, retrieval_accuracy


@dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters (paper defaults where the paper gives them).

    Attributes:
        batch_size: scans per batch (each with its proxy top-1 CAD), paper 64.
        k, sigma, num_samples: perturbed top-k settings of the loss (paper 5, 0.05, 1000).
        lr: Adam learning rate, constant (paper 3e-4).
        epochs: passes over the training scans.
        max_shift: random shifts in [-max_shift, max_shift] voxels per axis (paper 2).
        seed: seeds initialisation, batch order, shifts and top-k noise.
        device: "auto" (CUDA when available), "cpu" or "cuda".
        val_every: validate every this many epochs (and after the last).
        objective: name from ``model.objectives.OBJECTIVES`` (ignored when one is passed in).
        threads: torch CPU threads (None: leave torch's setting).
        neighbours: m > 0: each scan brings its proxy top-m CADs of the whole database into the
            batch (deduplicated), so the in-batch top-k target separates near neighbours; 0:
            its top-1 only (the paper). Top-k, listwise and embedding MSE objectives.
        max_steps: stop after this many optimiser steps (None: ``epochs`` full passes).
        thin: drop each occupied voxel of a training scan with a per-scan probability drawn in
            [0, thin] (``random_thinning``); 0: off.
        bank_every: > 0: whole-database targets (issue #19 hypothesis 2): each scan is scored
            against all C CADs, the batch's CADs live (with gradient) and the others from a
            memory bank of their embeddings, refreshed (eval mode) every this many steps; the
            target is the scan's whole P row. 0: in-batch targets (the paper).
        bank_samples: perturbed top-k samples per scan over the bank (the (B, n, C) noise is
            what costs: 100 keeps it at ~40 MB for B = 64).
        schedule: "constant" (the paper) or "cosine": the rate decays to 0 over the run
            (``learning_rate``); warmup: steps of linear warm-up first (0: none).
        flip: probability per batch of mirroring every grid of it, scans and CADs alike, in X
            (``random_flip``: the front and the up axis stay, and a mirrored scan still matches
            its mirrored CADs); 0: off.
        partial: probability per training scan of losing its back or its bottom, as against a
            wall or on the floor (``random_partial``); 0: off.
        temperature, target_temperature: the listwise objective's (``ListwiseObjective``); the
            student's ``temperature`` is also the ``views`` term's.
        mine: m' > 0: each scan also brings the student's own current top-m' CADs into the batch
            (``mined_rows``: its eval-mode embedding against every CAD's, the CADs re-embedded
            every ``mine_every`` steps), so the list holds the confusions the student makes and
            the proxy's target on them pushes them down; 0: off (it did not help: EXPERIMENTS.md).
        refit: probability per training scan of being read in its refitted box instead (``train``'s
            ``refit`` crops: the same object cut in the box fitted to its observed points, as the
            service fits a point query's), its proxy row staying the one of its own box: the
            student learns to answer from a loose, offset box what the teacher answers from a
            true one; 0: off (not adopted: EXPERIMENTS.md).
        ema: > 0: validate, checkpoint and return an exponential moving average of the weights
            (and BatchNorm statistics) with this decay (``ema_update``), not the last step's; 0: off
            (not adopted: EXPERIMENTS.md).
        dropout: probability of zeroing each flattened feature before the encoder's head while
            training (``Encoder.feature_dropout``; eval mode and the served network are unaffected),
            a regulariser against the student fitting its training scans and not others; 0: off
            (not adopted: EXPERIMENTS.md).
        views: > 0: the weight of a self-supervised term (``view_loss``): up to B / 2 of the batch's
            CADs also enter as one of their scan-like partial views (``geometry.visibility``), each
            asked to pick its own CAD among the batch's, so a CAD seen in part embeds near the
            whole; 0: off.
    """

    batch_size: int = 64
    k: int = 5
    sigma: float = 0.05
    num_samples: int = 1000
    lr: float = 3e-4
    epochs: int = 10
    max_shift: int = 2
    seed: int = 0
    device: str = "auto"
    val_every: int = 1
    objective: str = "topk"
    threads: int | None = None
    neighbours: int = 0
    max_steps: int | None = None
    thin: float = 0.0
    bank_every: int = 0
    bank_samples: int = 100
    schedule: str = "constant"
    warmup: int = 0
    flip: float = 0.0
    partial: float = 0.0
    temperature: float = 0.05
    target_temperature: float = 0.02
    mine: int = 0
    mine_every: int = 20
    ema: float = 0.0
    refit: float = 0.0
    views: float = 0.0
    dropout: float = 0.0

    def __post_init__(self) -> None:
        for name, low in (("batch_size", 2), ("k", 1), ("num_samples", 2), ("epochs", 0),
                          ("max_shift", 0), ("val_every", 1), ("bank_every", 0), ("bank_samples", 2),
                          ("warmup", 0), ("mine", 0), ("mine_every", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"TrainConfig.{name} must be an int >= {low}, got {value!r}")
        if self.k > self.batch_size:
            raise ValueError(f"TrainConfig.k ({self.k}) must be <= batch_size ({self.batch_size})")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"TrainConfig.schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        for name in ("flip", "partial", "refit"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
                raise ValueError(f"TrainConfig.{name} must be a probability in [0, 1], got {value!r}")
        if not (isinstance(self.ema, int | float) and not isinstance(self.ema, bool) and 0.0 <= self.ema < 1.0):
            raise ValueError(f"TrainConfig.ema must be a decay in [0, 1), got {self.ema!r}")
        if not (isinstance(self.dropout, int | float) and not isinstance(self.dropout, bool)
                and 0.0 <= self.dropout < 1.0):
            raise ValueError(f"TrainConfig.dropout must be a probability in [0, 1), got {self.dropout!r}")
        if not (isinstance(self.views, int | float) and not isinstance(self.views, bool)
                and math.isfinite(self.views) and self.views >= 0.0):
            raise ValueError(f"TrainConfig.views must be a weight >= 0, got {self.views!r}")
        for name in ("sigma", "lr", "temperature", "target_temperature"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"TrainConfig.{name} must be finite and > 0, got {value!r}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"TrainConfig.device must be auto, cpu or cuda, got {self.device!r}")

    def resolve_device(self) -> torch.device:
        """Returns the torch device ("auto": CUDA when available)."""
        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        return torch.device(self.device)


@dataclass
class TrainResult:
    """What ``train`` gives back: the trained encoder, the curves, and the summary record."""

    encoder: Encoder
    history: dict[str, list]
    record: dict = field(default_factory=dict)
    state: dict = field(default_factory=dict)


# settings a resumed run may change: how long it runs and where, not what it learns
RESUMABLE_CHANGES = ("epochs", "max_steps", "val_every", "threads", "device")

SCHEDULES = ("constant", "cosine")


def learning_rate(config: TrainConfig, step: int, total: int) -> float:
    """The rate of optimiser step ``step`` (0-based) of ``total``: ``config.lr`` after a linear
    warm-up of ``config.warmup`` steps, constant or decaying along a half cosine to 0 at ``total``."""
    if step < config.warmup:
        return config.lr * (step + 1) / config.warmup
    if config.schedule == "cosine":
        t = min(1.0, (step - config.warmup) / max(1, total - config.warmup))
        return config.lr * 0.5 * (1.0 + math.cos(math.pi * t))
    return config.lr


def random_flip(grids: torch.Tensor, rng: np.random.Generator, p: float) -> torch.Tensor:
    """Returns the batch's grids (B, R, R, R), all mirrored in X with probability ``p`` (one
    draw per batch, so scans and their CADs stay alike); ``p`` 0 draws nothing from ``rng``."""
    if not p:
        return grids
    return torch.flip(grids, dims=(1,)) if rng.random() < p else grids


def random_partial(grids: torch.Tensor, rng: np.random.Generator, p: float, deepest: float = 0.4) -> torch.Tensor:
    """Returns the scan grids (B, R, R, R) where each, with probability ``p``, lost its back (the
    +Z end: the front is -Z) or its bottom (the -Y end), a slab of 10% to ``deepest`` of the
    grid: a scan against a wall or on the floor. A grid the cut would empty stays whole; ``p``
    0 draws nothing from ``rng``."""
    if not p:
        return grids
    b, r = grids.shape[0], grids.shape[1]
    picked, back, depth = rng.random(b) < p, rng.random(b) < 0.5, rng.uniform(0.1, deepest, b)
    out = grids.clone()
    for i in np.flatnonzero(picked):
        cut = max(1, int(round(depth[i] * r)))
        if back[i]:
            out[i, :, :, r - cut:] = 0
        else:
            out[i, :, :cut, :] = 0
    empty = out.flatten(1).sum(1) == 0
    return torch.where(empty[:, None, None, None], grids, out)


def shift_grids(grids: torch.Tensor, shift: tuple[int, int, int]) -> torch.Tensor:
    """Returns (B, R, R, R) grids translated by ``shift`` voxels per axis, zero-filled."""
    r = grids.shape[1]
    out = torch.zeros_like(grids)
    src = tuple(slice(max(0, -d), r - max(0, d)) for d in shift)
    dst = tuple(slice(max(0, d), r - max(0, -d)) for d in shift)
    out[(slice(None), *dst)] = grids[(slice(None), *src)]
    return out


def random_thinning(grids: torch.Tensor, rng: np.random.Generator, most: float) -> torch.Tensor:
    """Returns the (B, R, R, R) grids with each occupied voxel dropped with a per-grid probability
    drawn in [0, ``most``]: sparser crops, as point clouds sent without a mesh give (issue #18).
    A grid keeps at least its first occupied voxel; ``most`` 0 draws nothing from ``rng``."""
    if not most:
        return grids
    b = grids.shape[0]
    p = torch.from_numpy(rng.uniform(0.0, most, size=(b, 1, 1, 1)).astype(np.float32)).to(grids.device)
    u = torch.from_numpy(rng.random(tuple(grids.shape), dtype=np.float32)).to(grids.device)
    thinned = grids * (u >= p)
    empty = thinned.flatten(1).sum(1) == 0
    return torch.where(empty[:, None, None, None], grids, thinned)


def random_shift(grids: torch.Tensor, rng: np.random.Generator, max_shift: int) -> torch.Tensor:
    """Returns the grids (B, R, R, R) shifted by one offset drawn in [-max_shift, max_shift]^3.

    The augmentation of the method and of the trained baselines; ``max_shift`` 0 returns the
    grids as they are and draws nothing from ``rng``.
    """
    if not max_shift:
        return grids
    shift = tuple(int(s) for s in rng.integers(-max_shift, max_shift + 1, 3))
    return shift_grids(grids, shift)


def validate(encoder: Encoder, validation: ValidationSet, database: CadDatabase,
             device: torch.device, cad_emb: np.ndarray | None = None) -> dict[str, float]:
    """Returns Top-1 / Top-5 of the encoder on the validation set against the whole database."""
    if cad_emb is None:
        cad_emb = embed_numpy(encoder, database.occupancy, database.scale, 128, device)
    q = embed_numpy(encoder, validation.scans.occupancy, validation.scans.scale, 128, device)
    return retrieval_accuracy(q @ cad_emb.T, validation.gt)


def ema_update(average: Encoder, encoder: Encoder, decay: float, step: int) -> None:
    """Moves ``average``'s weights and BatchNorm statistics towards ``encoder``'s after optimiser
    step ``step`` (1-based); integer buffers (BatchNorm's batch counts) are copied."""
    # a plain mean of the steps so far until 1/step falls below 1 - decay, so no random start lingers
    d = min(decay, 1.0 - 1.0 / step)
    with torch.no_grad():
        target = encoder.state_dict()
        for name, value in average.state_dict().items():
            if value.dtype.is_floating_point:
                value.lerp_(target[name], 1.0 - d)
            else:
                value.copy_(target[name])


def refit_scans(grids: torch.Tensor, scale: torch.Tensor, refit: TrainingScans | None, rows: np.ndarray,
                rng: np.random.Generator, p: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Returns the batch's grids (B + M, R, R, R) and scales (B + M, 3) where each of the B scans,
    with probability ``p``, is replaced by its crop ``rows`` of ``refit`` (the CADs stay); ``p``
    0 draws nothing from ``rng``."""
    if not p:
        return grids, scale
    picked = np.flatnonzero(rng.random(len(rows)) < p)
    if picked.size:
        grids, scale = grids.clone(), scale.clone()
        grids[picked] = torch.from_numpy(refit.occupancy[rows[picked]]).to(grids.device, grids.dtype)
        scale[picked] = torch.from_numpy(refit.scale[rows[picked]]).to(scale.device, scale.dtype)
    return grids, scale


def database_views(database: CadDatabase) -> np.ndarray:
    """Returns (C, V, R^3 / 8) uint8: every CAD's partial views (``geometry.visibility.partial_views``
    of its surface shell), bit-packed."""
    from geometry.overlap import surface_shell
    from geometry.visibility import partial_views

    return np.stack([np.packbits(partial_views(s).reshape(-1, s.size), axis=1)
                     for s in surface_shell(database.occupancy)])


def view_rows(views: np.ndarray, cads: np.ndarray, rng: np.random.Generator, most: int,
              resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Returns the positions (n,) in ``cads`` of up to ``most`` of the batch's CADs drawn without
    replacement, and their grids (n, R, R, R) bool, one random view of each."""
    pos = np.sort(rng.choice(len(cads), size=min(most, len(cads)), replace=False))
    pick = rng.integers(0, views.shape[1], size=len(pos))
    r = resolution
    grids = np.unpackbits(views[cads[pos], pick], axis=1, count=r**3).reshape(len(pos), r, r, r).astype(bool)
    return pos, grids


def view_loss(view_emb: torch.Tensor, cad_emb: torch.Tensor, positions: torch.Tensor, temperature: float) -> torch.Tensor:
    """The mean cross-entropy of each view's softmax over the batch's CADs (cosine / temperature)
    against its own CAD at ``positions``."""
    return torch.nn.functional.cross_entropy(view_emb @ cad_emb.T / temperature, positions)


def _check_training_scans(scans: object) -> TrainingScans:
    # exactly TrainingScans: a subclass or any other container could carry associations
    if type(scans) is not TrainingScans:
        raise TypeError(
            f"`scans` must be model.data.TrainingScans (crops without CAD ids), got {type(scans).__name__}"
        )
    names = {f.name for f in dataclasses.fields(TrainingScans)}
    extra = sorted(set(vars(scans)) - names)
    if extra:
        raise TypeError(f"`scans` carries attributes beyond the crop fields: {extra}")
    return scans


def _batch(scans: TrainingScans, database: CadDatabase, similarity: np.ndarray, positives: np.ndarray,
           rows: np.ndarray, device: torch.device, gen: torch.Generator, dedupe: bool = False,
           mined: np.ndarray | None = None) -> tuple[torch.Tensor, torch.Tensor, Batch]:
    """Returns one batch of scans ``rows``: (B + M, R, R, R) float grids and (B + M, 3) scales
    (the scans, then the M CADs they bring: ``positives`` (N,) their proxy top-1, or (N, m)
    their top-m, then ``mined`` (B, m') if given, deduplicated in order) and the ``Batch`` with
    the (B, M) in-batch P."""
    cads = positives[rows]  # (B,) or (B, m)
    if mined is not None:
        cads = np.concatenate([cads.reshape(len(rows), -1), mined], axis=1)
    if cads.ndim == 2 or dedupe:
        flat = cads.reshape(-1)
        _, first = np.unique(flat, return_index=True)
        cads = flat[np.sort(first)]  # (M,), each CAD once, in the order the scans bring them
    p = torch.from_numpy(similarity[rows][:, cads]).to(device)  # (B, B)
    grids = np.concatenate([scans.occupancy[rows], database.occupancy[cads]])  # (2B, R, R, R)
    scale = np.concatenate([scans.scale[rows], database.scale[cads]])  # (2B, 3)
    x = torch.from_numpy(grids).to(device, torch.float32)
    return x, torch.from_numpy(scale).to(device), Batch(torch.from_numpy(cads), p, gen)


def _against_bank(cad_emb: torch.Tensor, batch: Batch, bank: torch.Tensor,
                  proxy_rows: torch.Tensor) -> tuple[torch.Tensor, Batch]:
    """Returns the (C, E) CAD embeddings a scan is scored against (the bank, with the batch's
    M distinct CADs live so their gradient flows) and the batch over all C CADs (P rows (B, C)).
    The bank takes the batch's fresh embeddings."""
    rows = batch.cad_rows.to(bank.device)
    cads = bank.index_put((rows,), cad_emb)  # out of place: autograd reaches cad_emb
    bank[rows] = cad_emb.detach()
    every = torch.arange(bank.shape[0])
    return cads, Batch(every, proxy_rows, batch.generator)


def _train_step(encoder: Encoder, optimizer: torch.optim.Optimizer, objective: Objective,
                grids: torch.Tensor, scale: torch.Tensor, batch: Batch, step: int,
                bank: torch.Tensor | None = None, proxy_rows: torch.Tensor | None = None,
                views: tuple[torch.Tensor, float, float] | None = None) -> float:
    """Runs one optimiser step on a batch (scans, CADs and any CAD views in one siamese forward
    pass); returns the loss. With a ``bank``, the scans are scored against every CAD
    (``_against_bank``); ``views`` (positions (n,) of the last n grids' CADs, weight,
    temperature) adds ``view_loss``."""
    emb = encoder(grids, scale)  # (B + M [+ n], E)
    b = batch.proxy.shape[0]
    m = len(batch.cad_rows)
    scan_emb, cad_emb = emb[:b], emb[b:b + m]
    if bank is not None:
        cad_emb, batch = _against_bank(cad_emb, batch, bank, proxy_rows)
    loss = objective.loss(scan_emb, cad_emb, batch)
    if views is not None:
        positions, weight, temperature = views
        loss = loss + weight * view_loss(emb[b + m:], emb[b:b + m], positions, temperature)
    if not torch.isfinite(loss):
        raise FloatingPointError(f"training loss became {loss.item()} at step {step}")
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return float(loss.item())


def _embed_database(encoder: Encoder, database: CadDatabase, device: torch.device) -> torch.Tensor:
    """Returns (C, E) every CAD's eval-mode embedding, without gradient, on ``device``."""
    return torch.from_numpy(embed_numpy(encoder, database.occupancy, database.scale, 128, device)).to(device)


def mined_rows(encoder: Encoder, scans: TrainingScans, rows: np.ndarray, cad_bank: torch.Tensor, m: int,
               device: torch.device) -> np.ndarray:
    """Returns (B, m) the database rows of the m CADs the student now ranks first for each scan
    ``rows`` (eval-mode embeddings, no gradient, best first), against ``cad_bank`` (C, E)."""
    emb = torch.from_numpy(embed_numpy(encoder, scans.occupancy[rows], scans.scale[rows], 128, device))
    scores = emb.to(cad_bank.device) @ cad_bank.T  # (B, C)
    return torch.topk(scores, m, dim=1).indices.cpu().numpy()


def _positives(similarity: np.ndarray, neighbours: int) -> np.ndarray:
    """Returns each scan's proxy top-1 CAD (N,), or its top-m (N, m) best first, over the database."""
    if neighbours <= 0:
        return similarity.argmax(axis=1)
    m = neighbours
    part = np.argpartition(-similarity, m - 1, axis=1)[:, :m]
    return np.take_along_axis(part, np.argsort(-np.take_along_axis(similarity, part, 1), axis=1,
                                                kind="stable"), 1)


def _check_resume(config: TrainConfig, state: dict) -> None:
    saved = state["train_config"]
    now = dataclasses.asdict(config)
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}  # keys older runs lack
    # a decaying rate spans the run: its length is then part of what it learns
    free = RESUMABLE_CHANGES if config.schedule == "constant" else tuple(
        k for k in RESUMABLE_CHANGES if k not in ("epochs", "max_steps"))
    changed = sorted(k for k in now if k not in free and saved.get(k, defaults[k]) != now[k])
    if changed:
        raise ValueError("a resumed run must train as the saved one did; changed: "
                         + ", ".join(f"{k} ({saved.get(k)!r} -> {now[k]!r})" for k in changed))


def train(
    scans: TrainingScans,
    database: CadDatabase,
    proxy: Mapping[str, np.ndarray],
    config: TrainConfig = TrainConfig(),
    encoder_config: EncoderConfig | None = None,
    objective: Objective | None = None,
    validation: ValidationSet | None = None,
    progress: bool = True,
    on_validation: Callable[[Encoder, dict], None] | None = None,
    resume: dict | None = None,
    on_state: Callable[[dict], None] | None = None,
    refit: TrainingScans | None = None,
) -> TrainResult:
    """Trains an encoder on weak supervision and returns it with its curves and record.

    Args:
        scans: N training crops (``TrainingScans`` only; see the module docstring).
        database: the C CADs the proxy compares against.
        proxy: source name -> (N, C) proxy matrix (``model.proxy.SOURCES``); the objective's
            source must be present.
        config: hyper-parameters.
        encoder_config: architecture (default ``EncoderConfig("fast")``).
        objective: the loss (default ``make_objective(config.objective, k, sigma, num_samples)``).
        validation: crops with ground truth for periodic Top-1 / Top-5 (never for batches).
        progress: show a tqdm bar with the running loss.
        on_validation: called with (encoder, metrics) after each validation (checkpointing).
        resume: a state from ``TrainResult.state`` / ``on_state``: training continues exactly
            where it stopped (same weights, optimiser, RNGs, batch order, bank); ``config`` may
            differ from the saved one only in ``RESUMABLE_CHANGES``.
        on_state: called with the resumable state after each validation (after ``on_validation``).
        refit: the same N objects as ``scans``, in the same order, cut in other boxes (``cadret
            synth predicted --boxes fitted``); read with probability ``config.refit`` per scan.
    """
    scans = _check_training_scans(scans)
    if config.refit and refit is None:
        raise ValueError("`config.refit` > 0 needs the `refit` crops")
    if refit is not None:
        refit = _check_training_scans(refit)
        if refit.occupancy.shape != scans.occupancy.shape or not np.array_equal(refit.object_key, scans.object_key):
            raise ValueError("`refit` must hold the training scans' objects in their order "
                             f"({len(refit)} crops against {len(scans)})")
    if not isinstance(database, CadDatabase):
        raise TypeError(f"`database` must be model.data.CadDatabase, got {type(database).__name__}")
    if objective is None:
        objective = make_objective(config.objective, config.k, config.sigma, config.num_samples)
        if isinstance(objective, ListwiseObjective):
            objective = dataclasses.replace(objective, temperature=config.temperature,
                                            target_temperature=config.target_temperature)
    if config.bank_every:
        if not isinstance(objective, TopKObjective | ListwiseObjective):
            raise ValueError("`bank_every` needs the top-k or the listwise objective")
        if isinstance(objective, TopKObjective):
            objective = dataclasses.replace(objective, num_samples=config.bank_samples)
    if objective.source not in SOURCES or objective.source not in proxy:
        raise ValueError(f"`proxy` lacks the objective's source {objective.source!r}; has {sorted(proxy)}")
    similarity = np.asarray(proxy[objective.source], dtype=np.float32)  # (N, C) P of the objective's source
    if similarity.shape != (len(scans), len(database)):
        raise ValueError(f"proxy matrix has shape {similarity.shape}, expected {(len(scans), len(database))}")
    if len(scans) < config.batch_size:
        raise ValueError(f"{len(scans)} training scans are fewer than batch_size {config.batch_size}")
    if (config.neighbours > 0 or config.mine > 0) and not getattr(objective, "reads_neighbours", False):
        raise ValueError("`neighbours` and `mine` need the top-k, listwise or embedding MSE objective")
    if config.views and config.bank_every:
        raise ValueError("`views` works on in-batch targets; it cannot be combined with `bank_every`")
    if config.mine > len(database):
        raise ValueError(f"`mine` ({config.mine}) exceeds the {len(database)} database CADs")
    if resume is not None:
        _check_resume(config, resume)
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    device = config.resolve_device()
    torch.manual_seed(config.seed)
    encoder = Encoder(encoder_config or EncoderConfig("fast")).to(device)
    encoder.feature_dropout = config.dropout
    saved_encoder = (resume or {}).get("encoder_config")  # states written before it was kept lack it
    if saved_encoder is not None and saved_encoder != encoder.config.to_dict():
        changed = sorted(k for k in saved_encoder if saved_encoder[k] != encoder.config.to_dict().get(k))
        raise ValueError("a resumed run must use the saved encoder; changed: " + ", ".join(
            f"{k} ({saved_encoder[k]!r} -> {encoder.config.to_dict().get(k)!r})" for k in changed))
    optimizer = torch.optim.Adam(encoder.parameters(), lr=config.lr)
    average = None
    if config.ema:
        average = copy.deepcopy(encoder).eval()  # a copy draws no random numbers: training is unchanged
    kept = encoder if average is None else average  # what is validated, checkpointed and returned
    rng = np.random.default_rng(config.seed)
    gen = torch.Generator(device=device).manual_seed(config.seed)
    positives = _positives(similarity, config.neighbours)
    views = database_views(database) if config.views else None

    history: dict[str, list] = {"step": [], "loss": [], "val_epoch": [], "top1": [], "top5": []}
    record: dict = {"train_config": dataclasses.asdict(config), "objective": objective.describe(),
                    "encoder_config": encoder.config.to_dict(), "train_scans": len(scans),
                    "database_cads": len(database), "device": str(device)}
    if validation is not None and resume is None:
        record["baselines"] = {
            "random": random_baseline(validation.gt, len(database)),
            "untrained": validate(encoder, validation, database, device),
        }
        record["val_queries"] = len(validation)

    steps_per_epoch = len(scans) // config.batch_size
    total = steps_per_epoch * config.epochs
    if config.max_steps is not None:
        total = min(total, config.max_steps)
    step, start_epoch, start_batch, resume_order, bank, seconds_before = 0, 1, 0, None, None, 0.0
    cad_bank = None  # every CAD's embedding, for mining
    if resume is not None:
        encoder.load_state_dict(resume["encoder"])
        optimizer.load_state_dict(resume["optimizer"])
        if average is not None:
            average.load_state_dict(resume["ema_encoder"])
        rng.bit_generator.state = resume["rng"]
        gen.set_state(resume["generator"])
        torch.set_rng_state(resume["torch_rng"])
        if resume.get("cuda_rng") is not None and device.type == "cuda":
            torch.cuda.set_rng_state(resume["cuda_rng"])
        step, start_epoch, start_batch = resume["step"], resume["epoch"], resume["next_batch"]
        resume_order = resume["order"]
        bank = None if resume["bank"] is None else resume["bank"].to(device)
        cad_bank = None if resume.get("cad_bank") is None else resume["cad_bank"].to(device)
        history = {k: list(v) for k, v in resume["history"].items()}
        record.update({k: v for k, v in resume["record"].items() if k in ("baselines", "val_queries")})
        seconds_before = resume["train_seconds"]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=min(step, total), desc="train", unit="step")
    start_time = time.perf_counter()
    position = (start_epoch, start_batch, resume_order)

    def state() -> dict:
        epoch, next_batch, order = position
        return {"train_config": dataclasses.asdict(config), "encoder_config": encoder.config.to_dict(),
                "step": step, "epoch": epoch,
                "next_batch": next_batch, "order": order, "rng": rng.bit_generator.state,
                "generator": gen.get_state(), "torch_rng": torch.get_rng_state(),
                "cuda_rng": torch.cuda.get_rng_state() if device.type == "cuda" else None,  # dropout's
                "encoder": {k: v.detach().cpu().clone() for k, v in encoder.state_dict().items()},
                "optimizer": optimizer.state_dict(),
                "ema_encoder": None if average is None else {
                    k: v.detach().cpu().clone() for k, v in average.state_dict().items()},
                "bank": None if bank is None else bank.detach().cpu().clone(),
                "cad_bank": None if cad_bank is None else cad_bank.detach().cpu().clone(),
                "history": {k: list(v) for k, v in history.items()},
                "record": {k: record[k] for k in ("baselines", "val_queries") if k in record},
                "train_seconds": seconds_before + time.perf_counter() - start_time}

    for epoch in range(start_epoch, config.epochs + 1):
        if step >= total:
            break
        if resume_order is not None:
            order, first, resume_order = resume_order, start_batch, None
        else:
            order, first = rng.permutation(len(scans)), 0
        encoder.train()
        for b in range(first, steps_per_epoch):
            if step >= total:
                break
            if config.bank_every and (bank is None or step % config.bank_every == 0):
                bank = _embed_database(encoder, database, device)
            rows = order[b * config.batch_size : (b + 1) * config.batch_size]  # (B,)
            mined = None
            if config.mine:
                if cad_bank is None or step % config.mine_every == 0:
                    cad_bank = _embed_database(encoder, database, device)
                mined = mined_rows(encoder, scans, rows, cad_bank, config.mine, device)
            grids, scale, batch = _batch(scans, database, similarity, positives, rows, device, gen,
                                         dedupe=bool(config.bank_every), mined=mined)
            n_scans = batch.proxy.shape[0]
            grids, scale = refit_scans(grids, scale, refit, rows, rng, config.refit)
            view_term = None
            if views is not None:  # after the CADs, so the flip and shift below treat them alike
                cads = batch.cad_rows.numpy()
                pos, view_grids = view_rows(views, cads, rng, config.batch_size // 2, database.occupancy.shape[-1])
                grids = torch.cat([grids, torch.from_numpy(view_grids).to(grids.device, grids.dtype)])
                scale = torch.cat([scale, scale[n_scans + pos]])
                view_term = (torch.from_numpy(pos).to(device), config.views, config.temperature)
            if config.partial:  # the scans only: a CAD is whole
                grids = torch.cat([random_partial(grids[:n_scans], rng, config.partial), grids[n_scans:]])
            grids = random_flip(grids, rng, config.flip)
            grids = random_shift(grids, rng, config.max_shift)
            if config.thin:  # the scans only: the CADs are what a query is compared with
                grids = torch.cat([random_thinning(grids[:n_scans], rng, config.thin), grids[n_scans:]])
            if config.warmup or config.schedule != "constant":
                for group in optimizer.param_groups:
                    group["lr"] = learning_rate(config, step, total)
            proxy_rows = torch.from_numpy(similarity[rows]).to(device) if bank is not None else None
            loss = _train_step(encoder, optimizer, objective, grids, scale, batch, step, bank, proxy_rows, view_term)
            step += 1
            if average is not None:
                ema_update(average, encoder, config.ema, step)
            position = (epoch, b + 1, order) if b + 1 < steps_per_epoch else (epoch + 1, 0, None)
            history["step"].append(step)
            history["loss"].append(loss)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(epoch=epoch, loss=f"{np.mean(history['loss'][-20:]):.4f}")
        last = step >= total or epoch == config.epochs
        if validation is not None and (epoch % config.val_every == 0 or last):
            metrics = validate(kept, validation, database, device)
            history["val_epoch"].append(epoch)
            history["top1"].append(metrics["top1"])
            history["top5"].append(metrics["top5"])
            if bar is not None:
                bar.write(f"epoch {epoch}: val top1 {metrics['top1']:.3f} top5 {metrics['top5']:.3f}")
            if on_validation is not None:
                on_validation(kept, metrics)
            if on_state is not None:
                on_state(state())
        if last:
            break
    if bar is not None:
        bar.close()
    encoder.eval()
    final_state = state()
    record.update(
        epochs=config.epochs,
        steps=step,
        train_seconds=round(final_state["train_seconds"], 1),
        first_loss=history["loss"][0] if history["loss"] else None,
        final_loss=float(np.mean(history["loss"][-steps_per_epoch:])) if history["loss"] else None,
    )
    if history["top1"]:
        record["final_val"] = {"top1": history["top1"][-1], "top5": history["top5"][-1]}
    return TrainResult(encoder=kept, history=history, record=record, state=final_state)
