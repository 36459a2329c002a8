"""Sub-assemblies shared by several families: legs, handles, drawers, panels, carcasses.

All sizes in metres; +Y up, front towards -Z. Each helper adds closed parts to ``P``.
"""

from __future__ import annotations

import numpy as np

from synth.cads.parts import Parts, rotation, rounded_rect


def legs4(P: Parts, x_half: float, z_half: float, y0: float, y1: float, t: float,
          round_: bool = False, taper: float = 1.0, splay: float = 0.0,
          segments: int = 12) -> None:
    """Adds four legs whose tops sit at (+-x_half, y1, +-z_half); feet splay outwards."""
    for sx in (-1, 1):
        for sz in (-1, 1):
            top = np.array([sx * x_half, y1, sz * z_half])
            foot = np.array([sx * (x_half + splay), y0, sz * (z_half + splay)])
            if round_:
                P.cylinder(foot, top, t / 2 * taper, t / 2, segments=segments)
            else:
                P.frustum_box(y0, y1, (t * taper, t * taper), (t, t), center_xz=(foot[0], foot[2]),
                              top_shift_xz=(top[0] - foot[0], top[2] - foot[2]))


def handle(P: Parts, center: tuple, kind: int, length: float = 0.12,
           vertical: bool = False, face: str = "front") -> None:
    """Adds a handle on a face at ``center`` (3,): kind 0 bar, 1 knob, 2 flat pull.

    ``face`` is the side the handle stands out of: "front" (-Z) or "top" (+Y).
    """
    c = np.asarray(center, dtype=np.float64)
    out = np.array([0.0, 0.0, -1.0]) if face == "front" else np.array([0.0, 1.0, 0.0])
    along = np.array([0.0, 1.0, 0.0]) if vertical else np.array([1.0, 0.0, 0.0])
    if kind == 0:
        for s in (-0.5, 0.5):
            foot = c + along * s * length * 0.85
            P.cylinder(foot - out * 0.002, foot + out * 0.03, 0.005, segments=8)
        P.cylinder(c + out * 0.03 - along * length / 2, c + out * 0.03 + along * length / 2, 0.007,
                   segments=8)
    elif kind == 1:
        P.cylinder(c - out * 0.002, c + out * 0.02, 0.006, 0.012, segments=10)
    else:
        size = np.abs(along) * length + np.abs(out) * 0.02 + np.abs(np.cross(along, out)) * 0.018
        P.box(c + out * 0.01, size)


def drawer(P: Parts, x0: float, x1: float, y0: float, y1: float, z_front: float,
           handle_kind: int, gap: float = 0.004, thickness: float = 0.02,
           handle_len: float | None = None) -> None:
    """Adds a drawer front (slightly proud of ``z_front``) with a centred handle."""
    P.box_between((x0 + gap, y0 + gap, z_front - thickness), (x1 - gap, y1 - gap, z_front + 0.005))
    hl = handle_len if handle_len is not None else min(0.14, 0.5 * (x1 - x0))
    handle(P, ((x0 + x1) / 2, y1 - min(0.06, (y1 - y0) * 0.35) if y1 - y0 > 0.2 else (y0 + y1) / 2,
               z_front - thickness), handle_kind, hl)


def door(P: Parts, x0: float, x1: float, y0: float, y1: float, z_front: float,
         handle_kind: int, hinge_left: bool, gap: float = 0.004, thickness: float = 0.02,
         panel: bool = False) -> None:
    """Adds a door panel with a vertical handle on the side away from its hinge."""
    P.box_between((x0 + gap, y0 + gap, z_front - thickness), (x1 - gap, y1 - gap, z_front + 0.005))
    if panel and (x1 - x0) > 0.2 and (y1 - y0) > 0.3:
        m = 0.06
        P.box_between((x0 + m, y0 + m, z_front - thickness - 0.008), (x1 - m, y1 - m, z_front))
    hx = x1 - 0.05 if hinge_left else x0 + 0.05
    hy = min(y1 - 0.1, y0 + 1.0) if (y1 - y0) > 1.0 else (y0 + y1) / 2
    handle(P, (hx, hy, z_front - thickness), handle_kind, min(0.3, 0.35 * (y1 - y0)), vertical=True)


def carcass(P: Parts, w: float, h: float, d: float, t: float, y0: float = 0.0,
            back: bool = True, top: bool = True, bottom: bool = True, z0: float | None = None) -> None:
    """Adds a box carcass (sides, top, bottom, back) of outer size w x h x d from height y0."""
    zf = -d / 2 if z0 is None else z0
    zb = zf + d
    P.box_between((-w / 2, y0, zf), (-w / 2 + t, y0 + h, zb))
    P.box_between((w / 2 - t, y0, zf), (w / 2, y0 + h, zb))
    if top:
        P.box_between((-w / 2, y0 + h - t, zf), (w / 2, y0 + h, zb))
    if bottom:
        P.box_between((-w / 2, y0, zf), (w / 2, y0 + t, zb))
    if back:
        P.box_between((-w / 2, y0, zb - t), (w / 2, y0 + h, zb))


def panel_xy(P: Parts, width: float, height: float, thickness: float, center: tuple,
             radius: float = 0.0, tilt: float = 0.0) -> None:
    """Adds an upright panel (rounded rectangle in x-y, thickness along z) tilted back by
    ``tilt`` radians about its bottom edge; ``center`` (3,) is its bottom-centre."""
    tmp = Parts()
    if radius > 1e-3:
        tmp.prism(rounded_rect(width, height, radius, 3, center=(0, height / 2)), -thickness / 2,
                  thickness / 2)
        # prism polygon is (x, z); rotate so polygon z -> y (up), extrusion y -> z
        tmp = tmp.transformed(rotation("x", -np.pi / 2))
    else:
        tmp.box((0, height / 2, 0), (width, height, thickness))
    P.extend(tmp.transformed(rotation("x", tilt), center))


def star_base(P: Parts, radius: float, spokes: int, y: float, casters: bool,
              hub_r: float = 0.035) -> None:
    """Adds an office-chair star base: hub, ``spokes`` arms and optional casters."""
    P.cylinder((0, y, 0), (0, y + 0.06, 0), hub_r, segments=12)
    for k in range(spokes):
        a = 2 * np.pi * k / spokes + np.pi / 2
        R = rotation("y", a)
        P.frustum_box(y, y + 0.04, (0.05, radius), (0.035, radius), center_xz=(0, 0))
        arm = P.parts.pop()
        v, f = arm
        v = v.copy()
        v[:, 2] += radius / 2
        P.add(v @ R.T, f)
        end = R @ np.array([0.0, 0.0, radius])
        if casters:
            P.sphere((end[0], 0.025, end[2]), (0.025, 0.025, 0.02), segments=10)
            P.cylinder((end[0], 0.035, end[2]), (end[0], y + 0.01, end[2]), 0.008, segments=6)
        else:
            P.cylinder((end[0], 0.0, end[2]), (end[0], y + 0.01, end[2]), 0.015, segments=8)
