"""Draws docs/api/box_frame.png: the box frame, how the API's box forms map onto it, and what a
match's ``transform`` does.

Every box is read by the service's own code (``service.query.to_box`` on the request models)
and the CAD is placed by ``geometry.placement``, so the picture shows what the service does.

    PYTHONPATH=. .venv/bin/python scripts/box_frame_figure.py --out docs/api/box_frame.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

# box edges as corner index pairs of OrientedBox.corners() (corners in [-1, 1]^3 sign order)
_EDGES = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]

# plot coordinates of a +Y-up frame: (x, -z, y), a proper rotation, so up is up on the page
_Y_UP_VIEW = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _corners(center, extents, rotation) -> np.ndarray:
    signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float) * 2 - 1
    return np.asarray(center) + (signs * np.asarray(extents) / 2) @ np.asarray(rotation).T


def _box(ax, corners, view, **style) -> None:
    pts = corners @ view.T
    for i, j in _EDGES:
        ax.plot(*pts[[i, j]].T, **style)


def _mesh(ax, vertices, faces, view, color) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tris = (vertices @ view.T)[faces]
    ax.add_collection3d(Poly3DCollection(tris, facecolor=color, edgecolor="none", alpha=0.55))


def _arrow(ax, origin, direction, view, color, label, length=1.0) -> None:
    o, d = np.asarray(origin) @ view.T, np.asarray(direction) @ view.T * length
    ax.quiver(*o, *d, color=color, arrow_length_ratio=0.15, linewidth=2)
    ax.text(*(o + d * 1.12), label, color=color, fontsize=8, fontweight="bold")


def _frame_axes(ax, view, limits, title, axis_names) -> None:
    ax.set_title(title, fontsize=9.5, pad=2)
    lo, hi = limits
    plot_lo, plot_hi = (np.stack([lo, hi]) @ view.T).min(0), (np.stack([lo, hi]) @ view.T).max(0)
    ax.set_xlim(plot_lo[0], plot_hi[0])
    ax.set_ylim(plot_lo[1], plot_hi[1])
    ax.set_zlim(plot_lo[2], plot_hi[2])
    ax.set_box_aspect(plot_hi - plot_lo)
    ax.set_xlabel(axis_names[0], fontsize=8, labelpad=-8)
    ax.set_ylabel(axis_names[1], fontsize=8, labelpad=-8)
    ax.set_zlabel(axis_names[2], fontsize=8, labelpad=-8)
    ax.tick_params(labelsize=6, pad=-3)


def draw(out: Path) -> Path:
    from cadret.atomic import SHARED
    from geometry import placement
    from model.plotting import pyplot, save_png
    from service.query import to_box
    from service.schemas import Scan2CADBox, WorldAxisBox
    from synth.cads.cad_model import sample_model

    plt = pyplot()
    chair, _, _ = sample_model("chair", np.random.default_rng(3))  # normalised: +Y up, -Z front
    v, f = np.asarray(chair.vertices), np.asarray(chair.faces)
    cad_center, cad_extents = (v.min(0) + v.max(0)) / 2, v.max(0) - v.min(0)
    world = np.eye(3)
    fig = plt.figure(figsize=(13, 10.4))

    # (a) the box frame
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    _mesh(ax, v, f, _Y_UP_VIEW, "tab:blue")
    _box(ax, _corners(cad_center, cad_extents, world), _Y_UP_VIEW, color="0.3", linewidth=1)
    o = cad_center
    _arrow(ax, o, [1, 0, 0], _Y_UP_VIEW, "tab:red", "+X", 0.5)
    _arrow(ax, o, [0, 1, 0], _Y_UP_VIEW, "tab:green", "+Y up", 0.55)
    _arrow(ax, o, [0, 0, 1], _Y_UP_VIEW, "tab:purple", "+Z (back)", 0.66)
    _arrow(ax, o + [0, -0.2, 0], [0, 0, -1], _Y_UP_VIEW, "tab:orange", "front = -Z", 0.55)
    _frame_axes(ax, _Y_UP_VIEW, (-0.62 * np.ones(3), 0.62 * np.ones(3)),
                "(a) the box frame of every CAD, crop and query\n(ShapeNet v2: +Y up, -Z front; "
                "grid indices [x, y, z])", ("x", "-z  (front)", "y  (up)"))
    ax.view_init(elev=18, azim=55)

    # (b) a ScanNet (z-up) world-axis box
    heading = 0.8
    request = {"center": [1.5, 1.0, 0.45], "size": [0.8, 0.6, 0.9], "heading": heading, "up": "z"}
    box = to_box(WorldAxisBox.model_validate(request), "box")
    at_zero = to_box(WorldAxisBox.model_validate({**request, "heading": 0.0}), "box")
    ax = fig.add_subplot(2, 2, 2, projection="3d")
    _box(ax, _corners(at_zero.center, at_zero.extents, at_zero.rotation), world, color="0.6", linestyle="--",
         linewidth=1)
    _box(ax, _corners(box.center, box.extents, box.rotation), world, color="0.2", linewidth=1.4)
    c = box.center
    _arrow(ax, c, box.rotation[:, 0], world, "tab:red", "box +X", 0.75)
    _arrow(ax, c, box.rotation[:, 1], world, "tab:green", "box +Y = world +Z", 0.75)
    _arrow(ax, c, -box.rotation[:, 2], world, "tab:orange", "box front -Z", 0.85)
    _arrow(ax, c, -at_zero.rotation[:, 2], world, "0.45", "front at heading 0:\nworld +Y", 0.85)
    arc = np.linspace(0, heading, 20)
    ax.plot(c[0] - 0.6 * np.sin(arc), c[1] + 0.6 * np.cos(arc), np.full(20, c[2]), color="tab:orange")
    ax.text(c[0] - 0.6 * np.sin(heading / 2) - 0.05, c[1] + 0.6 * np.cos(heading / 2), c[2] + 0.05, "heading",
            color="tab:orange", fontsize=8)
    _frame_axes(ax, world, (np.array([0.6, 0.1, 0.0]), np.array([2.4, 1.9, 1.2])),
                '(b) ScanNet, z-up: {"center", "size": [dx, dy, dz], "heading", "up": "z"}\n'
                "size along world x, y, z at heading 0 (dashed); box extents = [dx, dz, dy];\n"
                f"turned by heading = {heading} rad about world +Z", ("world x", "world y", "world z (up)"))
    ax.view_init(elev=32, azim=-60)

    # (c) a Scan2CAD alignment
    trs_rotation = box.quaternion().tolist()  # the same pose as (b): R takes CAD +Y up onto world +Z
    trs = {"translation": [1.5, 1.0, 0.45], "rotation": trs_rotation, "scale": [0.9, 1.1, 0.8]}
    s2c = to_box(Scan2CADBox.model_validate({"trs": trs, "bbox": (cad_extents / 2).tolist(),
                                             "center": cad_center.tolist()}), "box")
    rot = np.asarray(box.rotation)
    placed = (v * trs["scale"]) @ rot.T + trs["translation"]
    ax = fig.add_subplot(2, 2, 3, projection="3d")
    _mesh(ax, placed, f, world, "tab:blue")
    _box(ax, _corners(s2c.center, s2c.extents, s2c.rotation), world, color="0.2", linewidth=1.4)
    _arrow(ax, s2c.center, s2c.rotation[:, 1], world, "tab:green", "CAD +Y -> world +Z", 0.75)
    _arrow(ax, s2c.center, -s2c.rotation[:, 2], world, "tab:orange", "CAD front -Z", 0.85)
    _frame_axes(ax, world, (np.array([0.6, 0.1, 0.0]), np.array([2.4, 1.9, 1.2])),
                '(c) Scan2CAD: {"trs": {translation T, rotation R (wxyz), scale S}, "bbox", "center"}\n'
                "box = T R S (center + bbox * [-1, 1]^3): the CAD's own box, placed by its trs\n"
                "(R carries the CAD frame's +Y up onto ScanNet's +Z)", ("world x", "world y", "world z (up)"))
    ax.view_init(elev=32, azim=-60)

    # (d) what a match's transform does
    transform = placement(cad_center, cad_extents, box)
    moved = v @ transform[:3, :3].T + transform[:3, 3]
    lo, hi = box.world_to_box(moved).min(0), box.world_to_box(moved).max(0)
    assert np.allclose(hi - lo, box.extents, atol=1e-9), "the placed CAD's box is the query box"
    ax = fig.add_subplot(2, 2, 4, projection="3d")
    _mesh(ax, moved, f, world, "tab:green")
    _box(ax, _corners(box.center, box.extents, box.rotation), world, color="0.2", linewidth=1.4)
    _arrow(ax, box.center, -box.rotation[:, 2], world, "tab:orange", "query box front -Z", 0.85)
    _frame_axes(ax, world, (np.array([0.6, 0.1, 0.0]), np.array([2.4, 1.9, 1.2])),
                "(d) a match's transform: the normalised CAD (a) into the query box (b)\n"
                "transform = box.matrix() @ diag(1 / cad_extents) @ translate(-cad_center):\n"
                "the CAD's box lands on the query box, stretched per axis; heading_turns k: box turned k x 90 deg",
                ("world x", "world y", "world z (up)"))
    ax.view_init(elev=32, azim=-60)
    fig.subplots_adjust(left=0.0, right=0.98, bottom=0.02, top=0.93, wspace=0.02, hspace=0.12)
    return save_png(fig, out, dpi=100, permissions=SHARED)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/api/box_frame.png"))
    args = parser.parse_args(argv)
    print(draw(args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
