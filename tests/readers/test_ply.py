"""readers.ply against trimesh's own loader (``trimesh.load(..., process=False)``) and against
the arrays the files were written from: the ScanNet layout, extra face properties, ASCII,
big-endian, quads and other polygons, and broken files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from readers.ply import PlyError, read_ply, write_ply

REAL_SCENE = Path(__file__).resolve().parents[2] / ".." / "shared" / "realdata" / "scannet" / "scene0000_00"


def _binary(path: Path, header: list[str], *blobs: bytes, endian: str = "little") -> Path:
    text = "\n".join(["ply", f"format binary_{endian}_endian 1.0", *header, "end_header"]) + "\n"
    path.write_bytes(text.encode() + b"".join(blobs))
    return path


def _same_as_trimesh(path: Path, data) -> None:
    ref = trimesh.load(path, process=False, force="mesh")
    np.testing.assert_array_equal(data.points, np.asarray(ref.vertices, np.float64))
    np.testing.assert_array_equal(data.faces, np.asarray(ref.faces, np.int64))


def test_scannet_layout_with_colours_and_labels(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(300, 3)).astype(np.float32)
    faces = rng.integers(0, 300, size=(500, 3))
    colors = rng.integers(0, 256, size=(300, 3)).astype(np.uint8)
    labels = rng.integers(0, 1200, size=300)
    path = tmp_path / "scene_vh_clean_2.labels.ply"
    write_ply(path, pts, faces, colors, labels)
    data = read_ply(path)
    assert data.vertex.dtype.names == ("x", "y", "z", "red", "green", "blue", "alpha", "label")
    np.testing.assert_array_equal(data.points, pts.astype(np.float64))
    np.testing.assert_array_equal(data.faces, faces)
    np.testing.assert_array_equal(data.colors, colors)
    np.testing.assert_array_equal(data.vertex["label"], labels)
    _same_as_trimesh(path, data)
    ref = trimesh.load(path, process=False)
    np.testing.assert_array_equal(ref.visual.vertex_colors[:, :3], colors)


def test_extra_face_property_binary_and_ascii(tmp_path):
    """A face element with a colour after its index list (the old reader refused it)."""
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], "<f4")
    tri = np.zeros(2, dtype=[("n", "u1"), ("v", "<i4", (3,)), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    tri["n"], tri["v"] = 3, [[0, 1, 2], [0, 2, 3]]
    tri["red"], tri["green"], tri["blue"] = [10, 20], [30, 40], [50, 60]
    header = ["element vertex 4", "property float x", "property float y", "property float z",
              "element face 2", "property list uchar int vertex_indices",
              "property uchar red", "property uchar green", "property uchar blue"]
    binary = _binary(tmp_path / "b.ply", header, pts.tobytes(), tri.tobytes())
    ascii_ = tmp_path / "a.ply"
    ascii_.write_text("\n".join(["ply", "format ascii 1.0", *header, "end_header",
                                 "0 0 0", "1 0 0", "1 1 0", "0 1 0", "3 0 1 2 10 30 50", "3 0 2 3 20 40 60"]) + "\n")
    for path in (binary, ascii_):
        data = read_ply(path)
        assert data.faces.tolist() == [[0, 1, 2], [0, 2, 3]], path.name
        np.testing.assert_array_equal(data.points, pts)
        _same_as_trimesh(path, data)


def test_big_endian_doubles_and_uint_indices(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(40, 3))
    faces = rng.integers(0, 40, size=(30, 3))
    vertex = np.zeros(40, dtype=[("x", ">f8"), ("y", ">f8"), ("z", ">f8"), ("intensity", ">u2")])
    vertex["x"], vertex["y"], vertex["z"] = pts.T
    vertex["intensity"] = np.arange(40) * 1000
    tri = np.zeros(30, dtype=[("n", ">u1"), ("v", ">u4", (3,))])
    tri["n"], tri["v"] = 3, faces
    path = _binary(tmp_path / "be.ply", ["element vertex 40", "property double x", "property double y",
                                         "property double z", "property ushort intensity", "element face 30",
                                         "property list uchar uint vertex_indices"],
                   vertex.tobytes(), tri.tobytes(), endian="big")
    data = read_ply(path)
    np.testing.assert_array_equal(data.points, pts)
    np.testing.assert_array_equal(data.faces, faces)
    np.testing.assert_array_equal(data.vertex["intensity"], np.arange(40) * 1000)
    assert data.vertex.dtype["x"].isnative
    _same_as_trimesh(path, data)


def test_binary_quads_are_triangulated_as_trimesh_does(tmp_path):
    # a 3 x 2 grid of unit quads: 6 quads, area 6
    xs, ys = np.meshgrid(np.arange(4), np.arange(3), indexing="ij")
    pts = np.stack([xs.ravel(), ys.ravel(), np.zeros(12)], axis=1).astype("<f4")
    quads = np.array([[3 * i + j, 3 * (i + 1) + j, 3 * (i + 1) + j + 1, 3 * i + j + 1]
                      for i in range(3) for j in range(2)])
    rows = np.zeros(len(quads), dtype=[("n", "u1"), ("v", "<i4", (4,))])
    rows["n"], rows["v"] = 4, quads
    path = _binary(tmp_path / "q.ply", ["element vertex 12", "property float x", "property float y",
                                        "property float z", "element face 6",
                                        "property list uchar int vertex_indices"], pts.tobytes(), rows.tobytes())
    data = read_ply(path)
    assert data.faces.shape == (12, 3)
    _same_as_trimesh(path, data)
    area = trimesh.Trimesh(data.points, data.faces, process=False).area
    assert area == pytest.approx(6.0)


def test_ascii_mixed_polygons_and_comments(tmp_path):
    path = tmp_path / "mixed.ply"
    path.write_text(
        "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 6\nproperty float x\nproperty float y\n"
        "property float z\nelement face 3\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\n2 1 0\n3 0 1 2\n4 0 2 3 1\n5 1 4 5 2 3\n"
    )
    data = read_ply(path)
    assert data.comments == ["made by hand"]
    assert data.faces.shape == (1 + 2 + 3, 3)
    _same_as_trimesh(path, data)


def test_points_only_and_bytes_input(tmp_path):
    pts = np.random.default_rng(2).normal(size=(25, 3)).astype(np.float32)
    path = tmp_path / "cloud.ply"
    write_ply(path, pts)
    for data in (read_ply(path), read_ply(path.read_bytes(), name="upload")):
        np.testing.assert_array_equal(data.points, pts)
        assert data.faces.shape == (0, 3) and data.colors is None


def _scannet_bytes(tmp_path) -> bytes:
    rng = np.random.default_rng(3)
    path = tmp_path / "s.ply"
    write_ply(path, rng.normal(size=(50, 3)), rng.integers(0, 50, size=(40, 3)),
              rng.integers(0, 256, size=(50, 3)))
    return path.read_bytes()


@pytest.mark.parametrize("cut", [1, 7, 200, 600], ids=lambda c: f"{c}-bytes-short")
def test_truncated_binary_is_a_ply_error_naming_the_file(tmp_path, cut):
    path = tmp_path / "cut.ply"
    path.write_bytes(_scannet_bytes(tmp_path)[:-cut])
    with pytest.raises(PlyError, match="cut.ply"):
        read_ply(path)


@pytest.mark.parametrize(
    "text",
    [
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n0 0 0\n1 0 0\n",  # one vertex short
        "ply\nformat ascii 1.0\nelement vertex 1000000000\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n0 0 0\n",  # a header that claims far more than the body
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n",
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty quaternion x\nend_header\n0\n",
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float a\nend_header\n0\n",
        "solid cube\nfacet normal 0 0 1\n",  # not a PLY
        "",
    ],
    ids=["ascii-short", "claims-1e9", "no-end-header", "unknown-type", "no-xyz", "stl", "empty"],
)
def test_broken_files_are_ply_errors_naming_the_file(tmp_path, text):
    path = tmp_path / "broken.ply"
    path.write_text(text)
    with pytest.raises(PlyError, match="broken.ply"):
        read_ply(path)


def test_binary_header_claiming_more_than_the_body(tmp_path):
    path = _binary(tmp_path / "huge.ply", ["element vertex 2000000000", "property float x", "property float y",
                                           "property float z"], np.zeros((2, 3), "<f4").tobytes())
    with pytest.raises(PlyError, match="huge.ply"):
        read_ply(path)


def test_binary_mixed_polygon_sizes_are_refused_by_name(tmp_path):
    """trimesh reads a binary list at its first row's size; a file mixing sizes is refused, not misread."""
    pts = np.zeros((5, 3), "<f4")
    # a quad then a triangle, padded so the body has the length a pair of quads would have
    body = (np.array([4], "u1").tobytes() + np.array([0, 1, 2, 3], "<i4").tobytes()
            + np.array([3], "u1").tobytes() + np.array([0, 1, 4], "<i4").tobytes() + b"\0\0\0\0")
    path = _binary(tmp_path / "mix.ply", ["element vertex 5", "property float x", "property float y",
                                          "property float z", "element face 2",
                                          "property list uchar int vertex_indices"], pts.tobytes(), body)
    with pytest.raises(PlyError, match="mix.ply.*mixes list sizes"):
        read_ply(path)


@pytest.mark.skipif(not REAL_SCENE.is_dir(), reason="../shared/realdata/scannet is absent")
def test_real_scannet_meshes_match_trimesh():
    for name in ("scene0000_00_vh_clean_2.ply", "scene0000_00_vh_clean_2.labels.ply"):
        path = REAL_SCENE / name
        data = read_ply(path)
        _same_as_trimesh(path, data)
        assert data.colors is not None and data.colors.shape == (81369, 3)
    assert "label" in read_ply(REAL_SCENE / "scene0000_00_vh_clean_2.labels.ply").vertex.dtype.names
