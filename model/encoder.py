"""Siamese 3D CNN encoder: occupancy grid + scale vector -> L2-normalised embedding.

One network embeds scan crops and CADs alike (METHOD.md section 3). Two architectures are
configurations of the same module:

- ``"paper"``: the authors' network, layer for layer: BatchNorm3d(1) on the input; three
  downscale blocks (Conv3d without bias, BatchNorm3d, ReLU) 1->32 (k8 s2 p3), 32->64
  (k4 s2 p1), 64->128 (k4 s2 p1), each followed by two residual blocks (conv3-BN-ReLU-conv3-BN,
  add, ReLU); flatten (128 x 4^3 = 8,192), concatenate the scale, Linear -> 128. About
  4.05 M parameters and about 0.96 G multiply-adds per object at 32^3.
- ``"fast"``: the same kind of network made lean for CPUs: a cheap stride-2 stem with 16
  channels, the residual blocks moved to the coarse 8^3 and 4^3 grids (one each), where a
  3x3x3 convolution costs 8x and 64x less than at 16^3. About 0.07 G multiply-adds per
  object; see ``docs/benchmarks/model.md`` for the measured throughput.
- ``"wide"``: the fast network with 1.5x the channels (24 / 48 / 96), for the capacity A/B.

Grids are ``[x, y, z]`` in the box frame (docs/ARCHITECTURE.md); the scale vector is the
unit-norm box extents, so the network sees proportions through ``scale`` only.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["ARCHS", "EncoderConfig", "Encoder", "FrozenEncoder", "cpu_bfloat16_supported", "embed_numpy"]


@dataclass(frozen=True)
class _Stage:
    """One downscale block (conv k/s/p to ``channels``, BN, ReLU) then ``blocks`` residual blocks."""

    channels: int
    kernel: int
    stride: int
    padding: int
    blocks: int


@dataclass(frozen=True)
class _Arch:
    """A named architecture: optional input BatchNorm3d(1) and three stride-2 stages."""

    input_norm: bool
    stages: tuple[_Stage, ...]


# Each architecture divides the grid by 8 (three stride-2 stages), so the final grid is R / 8.
ARCHS: dict[str, _Arch] = {
    # the authors' network (METHOD.md section 3)
    "paper": _Arch(
        input_norm=True,
        stages=(_Stage(32, 8, 2, 3, 2), _Stage(64, 4, 2, 1, 2), _Stage(128, 4, 2, 1, 2)),
    ),
    # lean CPU variant: no residual block at 16^3 (where a 3^3 conv costs 8x more than at
    # 8^3), 16/32/64 channels; no input BN: on a 0/1 grid it is an affine map that the
    # first conv's BN absorbs, yet it costs a full pass over the 32^3 input
    "fast": _Arch(
        input_norm=False,
        stages=(_Stage(16, 4, 2, 1, 0), _Stage(32, 4, 2, 1, 1), _Stage(64, 4, 2, 1, 1)),
    ),
    # the fast network with 1.5x the channels (~2.2x its multiply-adds): issue #19's capacity arm
    "wide": _Arch(
        input_norm=False,
        stages=(_Stage(24, 4, 2, 1, 0), _Stage(48, 4, 2, 1, 1), _Stage(96, 4, 2, 1, 1)),
    ),
}


@dataclass(frozen=True)
class EncoderConfig:
    """Hyper-parameters that fully determine the encoder's architecture (not its weights).

    Attributes:
        arch: ``"paper"`` (the authors' network) or ``"fast"`` (the lean CPU variant).
        embed_dim: size E of the L2-normalised embedding.
        resolution: grid size R (occupancy is R^3); a multiple of 8, at least 8.
        scale_dim: length of the scale vector concatenated before the final Linear layer.
    """

    arch: str
    embed_dim: int = 128
    resolution: int = 32
    scale_dim: int = 3

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise ValueError(f"EncoderConfig.arch must be one of {sorted(ARCHS)}, got {self.arch!r}")
        for name, low in (("embed_dim", 1), ("resolution", 8), ("scale_dim", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"EncoderConfig.{name} must be an int >= {low}, got {value!r}")
        if self.resolution % 8:
            raise ValueError(
                f"EncoderConfig.resolution must be a multiple of 8 (three stride-2 stages), "
                f"got {self.resolution}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Return the configuration as a JSON-serialisable dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EncoderConfig:
        """Build a configuration from :meth:`to_dict` output; unknown keys are an error."""
        if not isinstance(data, Mapping):
            raise ValueError(f"encoder config must be a mapping, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"encoder config has unknown keys {unknown}; known: {sorted(known)}")
        if "arch" not in data:
            raise ValueError("encoder config lacks the required key 'arch'")
        return cls(**dict(data))


class _ResidualBlock(nn.Module):
    """conv3-BN-ReLU-conv3-BN, add the input, ReLU; (B, C, D, D, D) -> same shape."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv3d(channels, channels, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm3d(channels)
        self.conv2 = nn.Conv3d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm3d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(y)) + x)


def _downscale(cin: int, stage: _Stage) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv3d(cin, stage.channels, stage.kernel, stage.stride, stage.padding, bias=False),
        nn.BatchNorm3d(stage.channels),
        nn.ReLU(inplace=True),
    )


class Encoder(nn.Module):
    """Siamese 3D CNN: (occupancy (B,R,R,R) float, scale (B,scale_dim)) -> (B,E) unit vectors."""

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        if not isinstance(config, EncoderConfig):
            raise ValueError(f"`config` must be an EncoderConfig, got {type(config).__name__}")
        self.config = config
        arch = ARCHS[config.arch]
        self.input_norm = nn.BatchNorm3d(1) if arch.input_norm else nn.Identity()
        layers: list[nn.Module] = []
        cin = 1
        for stage in arch.stages:
            layers.append(_downscale(cin, stage))
            layers.extend(_ResidualBlock(stage.channels) for _ in range(stage.blocks))
            cin = stage.channels
        self.features = nn.Sequential(*layers)
        side = config.resolution // 8
        self.flat_dim = cin * side**3
        self.head = nn.Linear(self.flat_dim + config.scale_dim, config.embed_dim)
        # a training-time regulariser (TrainConfig.dropout), not architecture: eval mode ignores it
        self.feature_dropout = 0.0
        # channels-last 3-D convolutions are faster with oneDNN on CPU (docs/benchmarks/model.md);
        # load_state_dict and .to(device) keep this memory format
        self.to(memory_format=torch.channels_last_3d)

    def forward(self, occupancy: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """Return L2-normalised embeddings (B, E).

        Args:
            occupancy: (B, R, R, R) or (B, 1, R, R, R) floating tensor, 1 = occupied.
            scale: (B, scale_dim) floating tensor (unit-norm box extents).
        """
        return self._embed(self._check_inputs(occupancy, scale), scale)

    def _embed(self, x: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """forward() without its input checks: x (B, 1, R, R, R) float, scale (B, scale_dim)."""
        x = x.contiguous(memory_format=torch.channels_last_3d)  # (B, 1, R, R, R)
        x = self.features(self.input_norm(x))  # (B, C, R/8, R/8, R/8)
        # flatten in (C, D, H, W) order whatever the memory format
        x = torch.cat([x.flatten(1), scale.to(x.dtype)], dim=1)  # (B, flat + scale_dim)
        if self.training and self.feature_dropout:
            x = F.dropout(x, self.feature_dropout)
        return F.normalize(self.head(x), dim=1)  # (B, E)

    def _check_inputs(self, occupancy: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        r, sd = self.config.resolution, self.config.scale_dim
        if not isinstance(occupancy, torch.Tensor) or not isinstance(scale, torch.Tensor):
            raise ValueError("`occupancy` and `scale` must be torch tensors")
        if occupancy.dim() == 4:
            occupancy = occupancy.unsqueeze(1)
        if occupancy.dim() != 5 or tuple(occupancy.shape[1:]) != (1, r, r, r):
            raise ValueError(
                f"`occupancy` must have shape (B, {r}, {r}, {r}) or (B, 1, {r}, {r}, {r}) for "
                f"resolution {r}, got {tuple(occupancy.shape)}"
            )
        if not occupancy.is_floating_point():
            raise ValueError(
                f"`occupancy` must be a floating tensor (0/1 values), got dtype {occupancy.dtype}"
            )
        if scale.dim() != 2 or scale.shape != (occupancy.shape[0], sd):
            raise ValueError(
                f"`scale` must have shape (B={occupancy.shape[0]}, {sd}), got {tuple(scale.shape)}"
            )
        if not scale.is_floating_point():
            raise ValueError(f"`scale` must be a floating tensor, got dtype {scale.dtype}")
        if not bool(torch.isfinite(scale).all()):
            raise ValueError("`scale` contains non-finite values (nan or inf)")
        if not bool(torch.isfinite(occupancy).all()):
            raise ValueError("`occupancy` contains non-finite values (nan or inf)")
        return occupancy

    def num_parameters(self) -> int:
        """Return the number of trainable parameters."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)


def _resolve_device(device: str | torch.device | None) -> torch.device:
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


class FrozenEncoder:
    """An eval-mode ``Encoder`` frozen into one TorchScript graph, for serving.

    ``torch.jit.trace`` + ``torch.jit.freeze`` (BatchNorm folded into the convolutions, the
    weights constants), and on CPU ``torch.jit.optimize_for_inference`` (the convolutions
    run as oneDNN ops at every batch size, batch 1 included). The point is the GIL: an eager
    forward returns to Python between its ~40 operators and must take the GIL back each
    time, so an encoder thread next to a busy event loop waits for the loop at every operator
    (docs/benchmarks/service.md, "the encoder threads, measured and rebuilt"). A frozen
    forward is one call that runs the whole graph in C++. Embeddings equal the eager ones to
    float32 rounding (tests/model/test_encoder.py). The graph shares the tensors that were not
    folded (the head) with ``encoder``: freeze a network that is done training, and do not
    change it.

    Args:
        encoder: the network; traced on its own device, in eval mode, without gradients.
        optimize: on CPU, also run ``torch.jit.optimize_for_inference`` (default); False
            keeps the plain frozen graph (for comparison: bench/bench_encoder.py --serving).
        half: on CUDA, run the graph in float16 (``encoder`` is converted to half, so pass a
            copy); inputs and embeddings stay float32 at the graph's boundary.
        bfloat16: run the graph in bfloat16 (on a copy of ``encoder``), inputs and embeddings
            float32 at the boundary; on CPU only where oneDNN has native bfloat16 kernels
            (``cpu_bfloat16_supported``), where it is ~1.4x faster at small batches
            (docs/benchmarks/model.md) and its embeddings keep a cosine >= 0.9999 with the
            float32 ones (tests/model/test_encoder.py).
    """

    def __init__(self, encoder: Encoder, optimize: bool = True, half: bool = False,
                 bfloat16: bool = False) -> None:
        if not isinstance(encoder, Encoder):
            raise ValueError(f"`encoder` must be an Encoder, got {type(encoder).__name__}")
        if encoder.training:
            raise ValueError("`encoder` must be in eval mode (call .eval()) to be frozen")
        self.config = encoder.config
        self.device = next(encoder.parameters()).device
        if half and bfloat16:
            raise ValueError("`half` and `bfloat16` exclude each other")
        if half and self.device.type != "cuda":
            raise ValueError(f"`half` needs an encoder on CUDA, this one is on {self.device}")
        if bfloat16 and self.device.type == "cpu" and not cpu_bfloat16_supported():
            raise ValueError("`bfloat16` on this CPU has no native oneDNN kernels (AVX512-BF16 / AMX)")
        self.half = bool(half)
        self.bfloat16 = bool(bfloat16)
        dtype = torch.float16 if half else torch.bfloat16 if bfloat16 else None
        r = encoder.config.resolution
        example = (
            torch.zeros(2, 1, r, r, r, device=self.device),
            torch.full((2, encoder.config.scale_dim), 0.5, device=self.device),
        )
        with torch.no_grad():
            net = encoder.half() if half else copy.deepcopy(encoder).to(torch.bfloat16) if bfloat16 else encoder
            module = _Unchecked(net, dtype).eval()
            traced = torch.jit.trace(module, example, check_trace=False)
            graph = torch.jit.freeze(traced)
            if optimize and self.device.type == "cpu" and torch.backends.mkldnn.is_available():
                # the graph's convolutions as oneDNN ops on oneDNN tensors (weights converted
                # once): without it PyTorch sends a 3x3x3 convolution of one small grid to its
                # slower native im2col kernel, which makes small batches (batch 1 above all)
                # expensive (docs/benchmarks/model.md; bench/bench_encoder.py --serving)
                graph = torch.jit.optimize_for_inference(graph)
            self._graph = graph
            for _ in range(3):  # the profiling executor settles its graph in the first calls
                self._graph(*example)

    def _embed(self, x: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """``Encoder._embed``: x (B, 1, R, R, R) float, scale (B, scale_dim) -> (B, E)."""
        return self._graph(x, scale)


class _Unchecked(nn.Module):
    """``Encoder._embed`` as a module's forward, for tracing (``dtype``: float16 or bfloat16
    inside, float32 at the boundary)."""

    def __init__(self, encoder: Encoder, dtype: torch.dtype | None = None) -> None:
        super().__init__()
        self.encoder = encoder
        self.dtype = dtype

    def forward(self, x: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        if self.dtype is not None:
            # unit length again in float32: a bfloat16 norm is off by ~1e-3, which a cosine
            # (a dot product with the float32 index embeddings) would carry
            return F.normalize(self.encoder._embed(x.to(self.dtype), scale.to(self.dtype)).float(), dim=1)
        return self.encoder._embed(x, scale)


def cpu_bfloat16_supported() -> bool:
    """Whether oneDNN runs bfloat16 convolutions natively on this CPU (AVX512-BF16 or AMX)."""
    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


def embed_numpy(
    encoder: Encoder | FrozenEncoder,
    occupancy: np.ndarray,
    scale: np.ndarray,
    batch_size: int = 64,
    device: str | torch.device | None = None,
) -> np.ndarray:
    """Return the embeddings (N, E) float32 of N grids, in eval mode and without gradient.

    Args:
        encoder: the network; its training mode and device are restored afterwards. A
            ``FrozenEncoder`` runs where it was frozen (``device`` must agree).
        occupancy: (N, R, R, R) bool array.
        scale: (N, scale_dim) finite floating array.
        batch_size: objects per forward pass.
        device: where to run; None = CUDA when available, else CPU.
    """
    if not isinstance(encoder, Encoder | FrozenEncoder):
        raise ValueError(f"`encoder` must be an Encoder or FrozenEncoder, got {type(encoder).__name__}")
    r, sd = encoder.config.resolution, encoder.config.scale_dim
    occupancy = np.asarray(occupancy)
    scale = np.asarray(scale)
    if occupancy.dtype != np.bool_:
        raise ValueError(f"`occupancy` must be a bool array, got dtype {occupancy.dtype}")
    if occupancy.ndim != 4 or occupancy.shape[1:] != (r, r, r):
        raise ValueError(
            f"`occupancy` must have shape (N, {r}, {r}, {r}) for resolution {r}, "
            f"got {occupancy.shape}"
        )
    n = occupancy.shape[0]
    if scale.ndim != 2 or scale.shape != (n, sd):
        raise ValueError(f"`scale` must have shape (N={n}, {sd}), got {scale.shape}")
    if not np.issubdtype(scale.dtype, np.floating):
        raise ValueError(f"`scale` must be a floating array, got dtype {scale.dtype}")
    if not np.isfinite(scale).all():
        raise ValueError("`scale` contains non-finite values (nan or inf)")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"`batch_size` must be an int >= 1, got {batch_size!r}")

    target = _resolve_device(device)
    if isinstance(encoder, FrozenEncoder):
        here = encoder.device
        if target.type != here.type or target.index not in (None, here.index):
            raise ValueError(f"`device` {target} differs from the FrozenEncoder's device {encoder.device}")
        original_device, was_training = target, False
    else:
        original_device, was_training = next(encoder.parameters()).device, encoder.training
    out = np.empty((n, encoder.config.embed_dim), dtype=np.float32)
    # moving or re-moding a module walks all its parameters: skip it when nothing changes
    # (the service calls this once per micro-batch on an encoder already on CPU, in eval)
    moved = original_device != target
    try:
        if moved:
            encoder.to(target)
        if was_training:
            encoder.eval()
        with torch.inference_mode():
            for start in range(0, n, batch_size):
                stop = min(start + batch_size, n)
                # (b, 1, R, R, R) from a bool array and finite scales, both checked above; read
                # as uint8 (the same 0/1 bytes): torch converts uint8 -> float32 much faster than
                # bool -> float32 (bench/bench_encoder.py --serving prints both)
                occ = torch.from_numpy(occupancy[start:stop].view(np.uint8)).to(target, torch.float32).unsqueeze(1)
                sc = torch.from_numpy(scale[start:stop]).to(target, torch.float32)
                out[start:stop] = encoder._embed(occ, sc).float().cpu().numpy()
    finally:
        if moved:
            encoder.to(original_device)
        if was_training:
            encoder.train()
    return out
