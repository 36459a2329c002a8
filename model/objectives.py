"""Training objectives: the paper's top-k retrieval loss and weakly-supervised baselines.

Every objective sees only what a training batch carries: in-batch embeddings and the in-batch
proxy similarity P (never a scan-CAD association). An objective names the proxy ``source``
it trains on ("combined" = 0.7 F_percep + 0.3 F_geo, "geometric", "perceptual"); the trainer
picks each scan's positive CAD (its proxy top-1 over the whole database) with that source too.

- ``TopKObjective``: METHOD.md 5.1 (``model.loss.topk_retrieval_loss``); k = 5 is the paper's,
  k = 1 and the geometric-/perceptual-only sources are its ablations.
- ``TripletObjective``: margin loss with the proxy top-1 CAD as positive, the other in-batch
  CADs as negatives (the paper's "triplet loss" ablation).
- ``EmbeddingMSEObjective``: regress the in-batch cosine matrix onto P (the "embedding MSE"
  ablation).
- ``ListwiseObjective``: cross-entropy of softmax(S / t) against softmax(P / t_P) over all the
  CADs the batch compares with (a distillation arm for issue #19, not the paper's loss).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import torch

from model.proxy.similarity import SOURCES


@dataclass(frozen=True)
class Batch:
    """One training batch: B scans and the M CADs they bring (M = B: each its proxy top-1).

    Attributes:
        cad_rows: (M,) int64 database rows of the CADs; with M = B, cad_rows[i] is scan i's
            proxy top-1 (what the triplet objective reads).
        proxy: (B, M) float32 in-batch proxy similarity P[scan i, CAD j] of the objective's source.
        generator: seeded generator for stochastic objectives (perturbed top-k noise).
    """

    cad_rows: torch.Tensor
    proxy: torch.Tensor
    generator: torch.Generator | None = None


@runtime_checkable
class Objective(Protocol):
    """A training loss over in-batch embeddings; ``source`` names the proxy matrix it needs.

    ``reads_neighbours`` (class attribute, default False): the loss reads any (B, M) batch, so
    scans may bring their proxy top-m CADs (``TrainConfig.neighbours``); False: it needs scan i's
    top-1 at CAD i."""

    source: str

    def loss(self, scan_emb: torch.Tensor, cad_emb: torch.Tensor, batch: Batch) -> torch.Tensor:
        """Returns the scalar loss of (B, E) scan and (B, E) CAD embeddings."""
        ...

    def describe(self) -> dict:
        """Returns the objective's name and settings (for the training record)."""
        ...


def _check_source(source: str) -> None:
    if source not in SOURCES:
        raise ValueError(f"`source` must be one of {SOURCES}, got {source!r}")


@dataclass(frozen=True)
class TopKObjective:
    """The paper's loss: perturbed top-k of S against soft top-k targets of P (METHOD.md 5.1)."""

    reads_neighbours: ClassVar[bool] = True
    k: int = 5
    sigma: float = 0.05
    num_samples: int = 1000
    source: str = "combined"

    def __post_init__(self) -> None:
        _check_source(self.source)
        if self.k < 1:
            raise ValueError(f"`k` must be >= 1, got {self.k}")

    def loss(self, scan_emb: torch.Tensor, cad_emb: torch.Tensor, batch: Batch) -> torch.Tensor:
        from model.loss import topk_retrieval_loss

        return topk_retrieval_loss(
            scan_emb, cad_emb, batch.proxy, k=self.k, sigma=self.sigma,
            num_samples=self.num_samples, generator=batch.generator,
        )

    def describe(self) -> dict:
        return {"name": "topk", "k": self.k, "sigma": self.sigma,
                "num_samples": self.num_samples, "source": self.source}


def _same_cad(batch: Batch) -> torch.Tensor:
    """Returns (B, B) bool: CAD j is the same database row as scan i's positive."""
    return batch.cad_rows[:, None] == batch.cad_rows[None, :]


@dataclass(frozen=True)
class TripletObjective:
    """Margin loss: s(scan, proxy top-1) > s(scan, other in-batch CAD) + margin, mean over negatives."""

    reads_neighbours: ClassVar[bool] = False
    margin: float = 0.2
    source: str = "combined"

    def __post_init__(self) -> None:
        _check_source(self.source)
        if not self.margin > 0:
            raise ValueError(f"`margin` must be > 0, got {self.margin}")

    def loss(self, scan_emb: torch.Tensor, cad_emb: torch.Tensor, batch: Batch) -> torch.Tensor:
        scores = scan_emb @ cad_emb.T  # (B, B)
        positive = scores.diagonal()[:, None]  # (B, 1)
        negative = ~_same_cad(batch)  # duplicates of the positive are no negatives
        hinge = torch.relu(self.margin - positive + scores) * negative
        return hinge.sum() / negative.sum().clamp(min=1)

    def describe(self) -> dict:
        return {"name": "triplet", "margin": self.margin, "source": self.source}


@dataclass(frozen=True)
class EmbeddingMSEObjective:
    """Mean squared error between the in-batch cosine matrix S and the proxy P."""

    reads_neighbours: ClassVar[bool] = True
    source: str = "combined"

    def __post_init__(self) -> None:
        _check_source(self.source)

    def loss(self, scan_emb: torch.Tensor, cad_emb: torch.Tensor, batch: Batch) -> torch.Tensor:
        scores = scan_emb @ cad_emb.T  # (B, B)
        return torch.mean((scores - batch.proxy) ** 2)

    def describe(self) -> dict:
        return {"name": "embedding_mse", "source": self.source}


@dataclass(frozen=True)
class ListwiseObjective:
    """Listwise distillation: each scan's softmax over the CADs of S / temperature is pulled onto
    that of P / target_temperature (the proxy's top-1 and top-5 differ by ~0.02, hence 0.02)."""

    reads_neighbours: ClassVar[bool] = True
    temperature: float = 0.05
    target_temperature: float = 0.02
    source: str = "combined"

    def __post_init__(self) -> None:
        _check_source(self.source)
        for name in ("temperature", "target_temperature"):
            if not getattr(self, name) > 0:
                raise ValueError(f"`{name}` must be > 0, got {getattr(self, name)!r}")

    def loss(self, scan_emb: torch.Tensor, cad_emb: torch.Tensor, batch: Batch) -> torch.Tensor:
        log_q = torch.log_softmax(scan_emb @ cad_emb.T / self.temperature, dim=1)  # (B, M)
        target = torch.softmax(batch.proxy.detach() / self.target_temperature, dim=1)
        return -(target * log_q).sum(dim=1).mean()

    def describe(self) -> dict:
        return {"name": "listwise", "temperature": self.temperature,
                "target_temperature": self.target_temperature, "source": self.source}


OBJECTIVES = ("topk", "topk1", "topk-geometric", "topk-perceptual", "triplet", "mse", "listwise")


def make_objective(name: str, k: int = 5, sigma: float = 0.05, num_samples: int = 1000) -> Objective:
    """Returns the named objective (one of ``OBJECTIVES``); the top-k ones use sigma, num_samples.

    "topk" uses ``k``; "topk1" is k = 1; "topk-geometric" / "topk-perceptual" train on one
    proxy component with ``k``.
    """
    if name == "topk":
        return TopKObjective(k=k, sigma=sigma, num_samples=num_samples)
    if name == "topk1":
        return TopKObjective(k=1, sigma=sigma, num_samples=num_samples)
    if name in ("topk-geometric", "topk-perceptual"):
        return TopKObjective(k=k, sigma=sigma, num_samples=num_samples, source=name.split("-")[1])
    if name == "triplet":
        return TripletObjective()
    if name == "mse":
        return EmbeddingMSEObjective()
    if name == "listwise":
        return ListwiseObjective()
    raise ValueError(f"`objective` must be one of {OBJECTIVES}, got {name!r}")
