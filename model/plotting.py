"""PNG figures: the training curves (``cadret train``'s curves.png) and the one PNG writer.

``python -m model.plotting CHECKPOINT_DIR...`` redraws each checkpoint's curves.png from its
record.json.

``save_png`` is shared with ``evaluation.figures`` (evaluation/ imports model/, never the
other way round). matplotlib loads inside the functions, so importing this module is light.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from cadret.atomic import PRIVATE, write_bytes_atomic


def pyplot():
    """Returns ``matplotlib.pyplot`` on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: Path | str, *, dpi: int = 110, permissions: int = PRIVATE) -> Path:
    """Writes a matplotlib figure as a PNG atomically (parents created), closes it, returns the path."""
    plt = pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue(), permissions=permissions)
    return Path(path)


def plot_curves(history: Mapping[str, list], path: Path | str, record: Mapping | None = None) -> None:
    """Writes the PNG of ``curves_figure``."""
    save_png(curves_figure(history, record), path, dpi=110)


def curves_figure(history: Mapping[str, list], record: Mapping | None = None):
    """Returns the figure of the loss (per step, smoothed) and validation Top-1 / Top-5 (per epoch).

    Without per-step losses in ``history`` (a record.json from before they were kept), the loss
    panel shows the record's first loss and final (last-epoch mean) loss instead."""
    from matplotlib.ticker import MaxNLocator

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    loss = np.asarray(history.get("loss", []), dtype=np.float64)
    if len(loss):
        w = max(1, len(loss) // 50)
        smooth = np.convolve(loss, np.ones(w) / w, mode="valid")
        axes[0].plot(history["step"], loss, alpha=0.25, color="C0", label="loss")
        axes[0].plot(history["step"][w - 1 :], smooth, color="C0", label=f"mean of {w}")
        axes[0].legend()
    elif record is not None and record.get("first_loss") is not None:
        steps = int(record.get("steps") or 1)
        points = [(1, record["first_loss"], "o", "first step")]
        if record.get("final_loss") is not None:
            points.append((steps, record["final_loss"], "s", "mean of the last epoch"))
        for x, y, marker, label in points:
            axes[0].plot([x], [y], marker, color="C0", label=f"{label}: {y:.3f}")
        axes[0].set_xlim(-0.05 * steps, 1.05 * steps)
        axes[0].legend()
        axes[0].set_title("per-step losses not kept in this record.json", fontsize=8)
    axes[0].set_xlabel("step")
    axes[0].set_ylabel("training loss")
    if history.get("val_epoch"):
        axes[1].plot(history["val_epoch"], history["top1"], "o-", label="val Top-1")
        axes[1].plot(history["val_epoch"], history["top5"], "s-", label="val Top-5")
        axes[1].legend()
    axes[1].set_xlabel("epoch")
    axes[1].set_ylabel("accuracy")
    for ax in axes:  # steps and epochs are counts: no 2.25 epochs
        ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    fig.tight_layout()
    return fig


def plot_checkpoint_curves(checkpoint: Path | str) -> Path:
    """Rewrites ``<checkpoint>/curves.png`` from the checkpoint's record.json (no training)."""
    from model.checkpoint import load_checkpoint

    record = load_checkpoint(checkpoint).record
    path = Path(checkpoint) / "curves.png"
    plot_curves(record.get("history", {}), path, record=record)
    return path


if __name__ == "__main__":
    import sys

    for folder in sys.argv[1:] or ["checkpoints/default"]:
        print(plot_checkpoint_curves(folder))
