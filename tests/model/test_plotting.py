"""model/plotting.py: the training curves, and their redraw from a checkpoint's record.json."""

from __future__ import annotations

import json

import numpy as np


def _ticks(axis) -> list[float]:
    lo, hi = axis.get_view_interval()
    return [t for t in axis.get_majorticklocs() if lo - 1e-9 <= t <= hi + 1e-9]


def test_epoch_and_step_ticks_are_whole_numbers():
    from model.plotting import curves_figure, pyplot

    history = {"step": list(range(1, 109)), "loss": list(np.linspace(-0.03, -0.17, 108)),
               "val_epoch": [2, 4], "top1": [0.10, 0.12], "top5": [0.21, 0.29]}
    fig = curves_figure(history)
    try:
        for ax in fig.axes:
            ticks = _ticks(ax.xaxis)
            assert len(ticks) >= 2 and all(float(t).is_integer() for t in ticks), ticks
        assert set(_ticks(fig.axes[1].xaxis)) >= {2.0, 4.0}
    finally:
        pyplot().close(fig)


def test_a_record_without_step_losses_shows_its_first_and_final_loss():
    from model.plotting import curves_figure, pyplot

    record = {"steps": 108, "first_loss": -0.035, "final_loss": -0.169,
              "history": {"val_epoch": [2, 4], "top1": [0.10, 0.12], "top5": [0.21, 0.29]}}
    fig = curves_figure(record["history"], record)
    try:
        points = {tuple(np.round(np.concatenate(line.get_data()), 3)) for line in fig.axes[0].lines}
        assert points == {(1.0, -0.035), (108.0, -0.169)}
    finally:
        pyplot().close(fig)


def test_plot_checkpoint_curves_redraws_from_the_record(tmp_path):
    import torch

    from model.checkpoint import load_checkpoint, save_checkpoint
    from model.encoder import Encoder, EncoderConfig
    from model.plotting import plot_checkpoint_curves

    torch.manual_seed(0)
    history = {"step": [1, 2, 3], "loss": [-0.1, -0.2, -0.25], "val_epoch": [1], "top1": [0.2], "top5": [0.4]}
    save_checkpoint(tmp_path / "ck", Encoder(EncoderConfig(arch="fast")), {"steps": 3, "history": history})
    path = plot_checkpoint_curves(tmp_path / "ck")
    assert path == tmp_path / "ck" / "curves.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the redraw touches no hashed file: the checkpoint still loads and verifies
    assert load_checkpoint(tmp_path / "ck").record["history"] == json.loads(json.dumps(history))
