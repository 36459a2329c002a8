"""`cadret voxelize`: mesh and point files -> .npz with occupancy and scale."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import trimesh

from geometry import commands


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="cadret")
    commands.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_voxelize_mesh_file(tmp_path):
    mesh_path = tmp_path / "box.obj"
    trimesh.creation.box(extents=(2.0, 1.0, 1.0)).export(mesh_path)
    out = tmp_path / "out" / "grid.npz"
    assert run(["voxelize", str(mesh_path), "--out", str(out), "--resolution", "16", "--padding", "1"]) == 0
    with np.load(out) as data:
        occ, scale = data["occupancy"], data["scale"]
    assert occ.shape == (16, 16, 16) and occ.dtype == bool
    assert occ.sum() == 14**3  # solid box fills the inner block
    np.testing.assert_allclose(scale, np.array([2, 1, 1]) / np.sqrt(6), rtol=1e-6)


def test_voxelize_point_file(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(5000, 3)) * [1.0, 0.5, 0.25]
    src = tmp_path / "pts.npy"
    np.save(src, pts)
    out = tmp_path / "grid.npz"
    assert run(["voxelize", str(src), "--out", str(out)]) == 0
    with np.load(out) as data:
        occ = data["occupancy"]
    assert occ.shape == (32, 32, 32)
    assert occ[2:30, 2:30, 2:30].sum() == occ.sum() and occ.sum() > 3000
    txt = tmp_path / "pts.xyz"
    np.savetxt(txt, pts)
    assert run(["voxelize", str(txt), "--out", str(tmp_path / "g2.npz")]) == 0


def test_voxelize_bad_inputs(tmp_path):
    with pytest.raises(FileNotFoundError):
        run(["voxelize", str(tmp_path / "absent.obj"), "--out", str(tmp_path / "x.npz")])
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    with pytest.raises(ValueError, match="empty.obj"):
        run(["voxelize", str(empty), "--out", str(tmp_path / "x.npz")])
    with pytest.raises(ValueError, match="padding"):
        run(["voxelize", str(empty), "--out", str(tmp_path / "x.npz"), "--resolution", "4", "--padding", "2"])
    assert not (tmp_path / "x.npz").exists()
