"""The real-data check's inputs: axis alignment from SOURCES.md, ScanNet label -> synset map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evaluation.realcheck import axis_alignment_from_sources
from readers.scannet import read_label_map

LABEL_MAP = "scannet/meta/scannetv2-labels.combined.tsv"


def _real_file(realdata: Path, relative: str) -> Path:
    """A file of the real sample data (`realdata`, tests/conftest.py); skips when it is missing."""
    path = realdata / relative
    if not path.is_file():
        pytest.skip(f"real data file absent: {path}")
    return path


def test_axis_alignment_of_scene0000(realdata):
    a = axis_alignment_from_sources(_real_file(realdata, "SOURCES.md"))
    assert a.shape == (4, 4)
    assert a[0, 0] == pytest.approx(0.945519) and a[0, 3] == pytest.approx(-5.384390)
    np.testing.assert_allclose(a[3], [0, 0, 0, 1])
    # a rotation about Z plus a translation
    np.testing.assert_allclose(a[:3, :3] @ a[:3, :3].T, np.eye(3), atol=1e-5)


def test_axis_alignment_missing_is_an_error(tmp_path):
    p = tmp_path / "SOURCES.md"
    p.write_text("no matrix here, axisAlignment unknown")
    with pytest.raises(ValueError, match="no axisAlignment"):
        axis_alignment_from_sources(p)


def test_label_map(realdata):
    labels = read_label_map(_real_file(realdata, LABEL_MAP))
    assert labels["chair"] == "03001627"
    assert labels["table"] == "04379243"
    assert labels["trash can"] == labels["trash bin"] == "02747177"
    assert labels["couch"] == "04256520"
    assert "wall" not in labels  # no ShapeNet synset


def test_label_spelling_fallback(realdata):
    from evaluation.realcheck import map_label

    labels = read_label_map(_real_file(realdata, LABEL_MAP))
    assert map_label("trashcan", labels) == "02747177"  # scene0000_00 spells it without a space
    assert map_label("stool", labels) is None


def test_category_grades_rank_the_first_right_category_and_its_share_of_the_top_10():
    from evaluation.realcheck import category_grades

    ranked = ["b"] * 3 + ["a"] + ["b"] * 6 + ["a"] * 2 + ["b"] * 38
    assert category_grades(ranked, "a") == (4, 0.1, 0.06)  # the 11th "a" lies beyond the top 10
    assert category_grades(ranked, "b") == (1, 0.9, 0.94)
    assert category_grades(ranked, "c") == (None, 0.0, 0.0)
    assert category_grades([], "a") == (None, 0.0, 0.0)


def test_instance_mesh_keeps_only_the_faces_wholly_of_the_instance():
    from evaluation.realcheck import instance_mesh

    vertices = np.arange(18, dtype=float).reshape(6, 3)
    faces = np.array([[0, 1, 2], [2, 3, 4], [3, 4, 5], [0, 4, 5]])
    part = instance_mesh(vertices, faces, np.array([2, 3, 4, 5]))
    np.testing.assert_array_equal(part.faces, [[2, 3, 4], [3, 4, 5]])
    assert part.vertices is vertices  # indices stay valid


def _shapes() -> tuple[np.ndarray, np.ndarray]:
    """Six grids of distinct, not turn-symmetric shapes, and their scale vectors."""
    r = np.arange(32)
    x, y, z = np.meshgrid(r, r, r, indexing="ij")
    inner = (x >= 2) & (x < 30) & (y >= 2) & (y < 30) & (z >= 2) & (z < 30)
    grids = [
        inner & (x < 12),                                   # a slab at -X
        inner & (z > 22),                                   # a slab at +Z
        inner & (y < 8) | inner & (x < 6) & (z < 6),        # a plate with a post in one corner
        inner & ((x - 8) ** 2 + (z - 20) ** 2 < 30),        # an off-centre column
        inner & (y > 20) & (x > 16),                        # a high block at +X
        inner & ((x + z) < 24),                             # a wedge
    ]
    scales = np.array([[1, 1, 1], [2, 1, 1], [1, 2, 1], [1, 1, 2], [2, 2, 1], [1, 2, 2]], dtype=np.float32)
    return np.stack(grids), scales / np.linalg.norm(scales, axis=1, keepdims=True)


@pytest.mark.parametrize("source", ["geometric", "combined"])
def test_teacher_finds_a_turned_cad_only_with_the_heading_search(source):
    """A query that is CAD i turned by a quarter turn: the brute-force proxy over 4 headings
    ranks CAD i first (its own grid is among the turns); with 1 heading the geometry does not."""
    from types import SimpleNamespace

    from evaluation.realcheck import teacher_ranking
    from geometry.overlap import turn_grid, turn_scale

    occ, scale = _shapes()
    db = [SimpleNamespace(occupancy=occ[:4], scale=scale[:4]), SimpleNamespace(occupancy=occ[4:], scale=scale[4:])]
    q_occ = np.stack([turn_grid(g, 1) for g in occ])
    q_scale = np.stack([turn_scale(s, 1) for s in scale])
    top4 = teacher_ranking(q_occ, q_scale, db, 4, source)
    assert [int(t[0]) for t in top4] == list(range(6))
    if source == "geometric":
        top1 = teacher_ranking(q_occ, q_scale, db, 1, source)
        assert [int(t[0]) for t in top1] != list(range(6))


def test_teacher_on_shells_finds_the_cad_whose_surface_the_scan_saw():
    """The scan of a solid cube shows its surface shell. Against solids, F_geo prefers a CAD of two
    of the cube's faces (IoU 780 / 2,168 = 0.36) to the cube itself (2,168 / 8,000 = 0.27); against
    the CADs' shells the cube scores 1 and ranks first."""
    from types import SimpleNamespace

    from evaluation.realcheck import teacher_ranking
    from geometry.overlap import surface_shell

    cube = np.zeros((32, 32, 32), dtype=bool)
    cube[6:26, 6:26, 6:26] = True
    faces = np.zeros_like(cube)
    faces[6, 6:26, 6:26] = faces[6:26, 6:26, 6] = True
    occ = np.stack([faces, cube])
    scale = np.full((2, 3), 3 ** -0.5, dtype=np.float32)
    db = [SimpleNamespace(occupancy=occ, scale=scale)]
    query = surface_shell(cube[None])
    assert int(teacher_ranking(query, scale[:1], db, 1, "geometric")[0][0]) == 0
    assert int(teacher_ranking(query, scale[:1], db, 1, "geometric", shells=True)[0][0]) == 1


def test_instance_crops_hold_a_part_of_the_box_crops_points(realdata):
    """The instance's own faces are a subset of the surface in its box: never more points, and
    fewer wherever a neighbour, the floor or a wall reaches into the box (most instances)."""
    from evaluation.realcheck import scene_queries

    _real_file(realdata, "SOURCES.md")
    box, _ = scene_queries(realdata, 32, "box")
    inst, facts = scene_queries(realdata, 32, "instance")
    assert facts["crop"] == "instance" and len(box) == len(inst)
    assert all(b.object_id == i.object_id and b.label == i.label for b, i in zip(box, inst, strict=True))
    assert all(i.points <= b.points for b, i in zip(box, inst, strict=True))
    assert sum(i.points < b.points for b, i in zip(box, inst, strict=True)) > len(box) // 2
    with pytest.raises(ValueError, match="crop"):
        scene_queries(realdata, 32, "segment")


def test_run_check_refuses_negative_size_settings_before_reading_anything(tmp_path):
    from evaluation.realcheck import run_check

    for option in ("size_tau", "size_prior"):
        with pytest.raises(ValueError, match=f"`{option}` must be >= 0"):
            run_check(None, tmp_path, tmp_path, None, **{option: -1.0})
