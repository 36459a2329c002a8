"""Clutter inside object boxes and chairs tucked under tables (synth/scans/room.py)."""

from __future__ import annotations

import numpy as np
import trimesh

from geometry import OrientedBox
from synth.scans.room import (
    _B,
    PlacedObject,
    RoomConfig,
    _footprint,
    _overlap,
    layout_room,
    solid_grid,
    solids_collide,
    support_item,
)

TABLE, CHAIR = "04379243", "03001627"


def _table(top=(1.2, 0.04, 0.8), height=0.75, leg=0.05) -> trimesh.Trimesh:
    """A table in the CAD frame (Y up), centred on its bounding box: a top on four legs."""
    w, t, d = top
    parts = [trimesh.creation.box([w, t, d], trimesh.transformations.translation_matrix([0, height - t / 2, 0]))]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(trimesh.creation.box(
                [leg, height - t, leg],
                trimesh.transformations.translation_matrix([sx * (w - leg) / 2, (height - t) / 2, sz * (d - leg) / 2])))
    m = trimesh.util.concatenate(parts)
    m.apply_translation(-m.bounding_box.centroid)
    return m


def _placed(mesh, center_xy, yaw=0.0, synset=TABLE) -> PlacedObject:
    ext = mesh.bounding_box.extents
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    box = OrientedBox.from_matrix([center_xy[0], center_xy[1], ext[1] / 2], ext, rz @ _B)
    return PlacedObject(0, synset, mesh, box, yaw, "free")


def test_support_items_rest_on_the_top_or_on_the_floor_beneath_it():
    table = _placed(_table(), (2.0, 2.0), yaw=0.4)
    occ = solid_grid(table.mesh_local, 24)
    rng = np.random.default_rng(0)
    items = [it for it in (support_item(table, occ, rng) for _ in range(200)) if it is not None]
    assert len(items) > 100
    bottoms = np.array([it.center[2] - it.extents[1] / 2 for it in items])
    tops = np.array([it.center[2] + it.extents[1] / 2 for it in items])
    on_top = np.isclose(bottoms, 0.75, atol=0.04)
    beneath = np.isclose(bottoms, 0.0, atol=1e-9)
    assert on_top.any() and beneath.any()
    assert np.all(on_top | beneath)  # nothing floats on a leg or in the air
    assert np.all(tops[beneath] < 0.71)  # under the top, not through it
    for it in items:  # inside the table's footprint
        local = table.box.world_to_box(it.corners())
        assert np.all(np.abs(local[:, [0, 2]]) <= table.box.extents[[0, 2]] / 2 + 1e-6)


def test_support_item_skips_a_solid_without_supports():
    # a thin vertical pole: no level covers the footprint, nothing is above the floor
    pole = _placed(trimesh.creation.box([0.3, 1.5, 0.3]), (1.0, 1.0))
    occ = np.zeros((24, 24, 24), bool)
    occ[11:13, :, 11:13] = True
    rng = np.random.default_rng(1)
    assert all(support_item(pole, occ, rng) is None for _ in range(50))


def test_solids_collide_sees_a_leg_but_not_the_space_under_the_top():
    table = _placed(_table(), (2.0, 2.0))
    occ_t = solid_grid(table.mesh_local, 24)
    stool = trimesh.creation.box([0.3, 0.4, 0.3])
    occ_s = solid_grid(stool, 24)
    under = _placed(stool, (2.0, 2.0), synset=CHAIR)
    at_leg = _placed(stool, (2.0 + 0.575, 2.0 + 0.375), synset=CHAIR)
    assert not solids_collide(under.box, occ_s, table.box, occ_t)
    assert solids_collide(at_leg.box, occ_s, table.box, occ_t)


def test_chairs_get_tucked_under_tables_without_intersecting():
    chair = trimesh.creation.box([0.45, 0.45, 0.45])  # seat-high block: fits under a 0.71 m top
    meshes = [(CHAIR, chair.copy(), "fresh") for _ in range(4)] + [(TABLE, _table(), "fresh")]
    tucked = 0
    for seed in range(6):
        room = layout_room(meshes, np.random.default_rng([seed, 3]), RoomConfig(p_tucked=1.0))
        assert room.objects[0].synset == TABLE  # tables are placed first
        t = room.objects[0]
        occ_t = solid_grid(t.mesh_local, 24)
        for o in room.objects[1:]:
            if o.placement == "tucked":
                tucked += 1
                assert not solids_collide(o.box, solid_grid(o.mesh_local, 24), t.box, occ_t)
                # the chair reaches under the top: the footprints overlap
                assert _overlap(_footprint(o.box.center[:2], o.box.extents[[0, 2]] / 2, o.yaw),
                                _footprint(t.box.center[:2], t.box.extents[[0, 2]] / 2, t.yaw))
    assert tucked >= 3



def test_items_per_m2_put_more_items_on_larger_objects():
    big = _table(top=(2.4, 0.04, 1.2))
    base, dense = [], []
    for seed in range(5):
        for out, cfg in ((base, RoomConfig(clutter=(0, 0))), (dense, RoomConfig(clutter=(0, 0), items_per_m2=4.0))):
            room = layout_room([(TABLE, big.copy(), "fresh")], np.random.default_rng([seed, 5]), cfg)
            out.append(len(room.clutter_boxes))  # no floor clutter: every box is an item on or under the table
    # 4 per m^2 of a 2.88 m^2 footprint: ~11.5 more tries per table (some find no support)
    assert np.mean(dense) > np.mean(base) + 4


def test_item_size_range_bounds_the_items():
    cfg = RoomConfig(clutter=(0, 0), item_min=(0.3, 0.2, 0.3), item_max=(0.4, 0.3, 0.4))
    room = layout_room([(TABLE, _table(top=(2.0, 0.04, 1.2)).copy(), "fresh")], np.random.default_rng(1), cfg)
    assert room.clutter_boxes
    for cb in room.clutter_boxes:
        assert 0.3 <= cb.extents[0] <= 0.4 and 0.3 <= cb.extents[2] <= 0.4 and cb.extents[1] <= 0.3


def test_floor_clutter_by_object_stands_next_to_an_object_without_overlap():
    meshes = [(TABLE, _table(), "fresh"), (CHAIR, trimesh.creation.box([0.45, 0.9, 0.45]), "fresh")]
    against = {}
    for name, p in (("by_object", 1.0), ("anywhere", 0.0)):
        flags = []
        for seed in range(3):
            cfg = RoomConfig(clutter=(4, 4), p_items=0.0, p_clutter_by_object=p)
            room = layout_room(meshes, np.random.default_rng([seed, 9]), cfg)
            for cb in room.clutter_boxes:
                yaw = float(np.arctan2(cb.rotation[1, 0], cb.rotation[0, 0]))
                fp = _footprint(cb.center[:2], cb.extents[[0, 2]] / 2, yaw)
                near = False
                for o in room.objects:
                    assert not _overlap(fp, _footprint(o.box.center[:2], o.box.extents[[0, 2]] / 2, o.yaw))
                    # centre distance to the object's footprint rectangle, in the object's frame
                    local = o.box.world_to_box(cb.center[None])[0][[0, 2]]
                    out = np.linalg.norm(np.maximum(np.abs(local) - o.box.extents[[0, 2]] / 2, 0))
                    near |= bool(out <= cb.extents[[0, 2]].max() / 2 + 0.06)
                flags.append(near)
        against[name] = np.mean(flags)
    assert against["by_object"] > 0.8 and against["anywhere"] < 0.5, against


def test_an_object_longer_than_the_room_is_left_out_not_a_crash():
    """An object wider than the wall it is set against gets no spot (numpy raised `high - low < 0`)."""
    long_box = trimesh.creation.box([3.6, 0.5, 0.6])  # longer than either wall of a 3.2 m room
    chair = trimesh.creation.box([0.45, 0.8, 0.45])
    room = layout_room([(CHAIR, long_box, "fresh"), (CHAIR, chair, "fresh")], np.random.default_rng(0),
                       RoomConfig(size_x=(3.2, 3.2), size_y=(3.2, 3.2), p_wall=1.0))
    extents = sorted(tuple(np.round(o.box.extents, 2)) for o in room.objects)
    assert extents == [(0.45, 0.8, 0.45)]
