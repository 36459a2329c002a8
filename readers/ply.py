"""PLY files: a thin layer over trimesh's PLY reader (``trimesh.exchange.ply``), and the writer
of the ScanNet layout.

trimesh parses the header and body (binary little/big-endian and ASCII, scalar and list
properties on any element); this module keeps the project's ``PlyData`` shape (the vertex
properties as one structured array, triangles as (F, 3) int64, other polygons triangulated
as trimesh does), checks that the body holds what the header declares, and names the file
in its errors. trimesh cannot read binary faces of mixed polygon sizes: a PlyError says so.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cadret.atomic import atomic_write


class PlyError(ValueError):
    """A PLY file is malformed or unsupported; the message names the file."""


@dataclass
class PlyData:
    """Arrays of a PLY file.

    Attributes:
        vertex: structured (V,) array with the vertex properties (x, y, z, red, ...).
        faces: (F, 3) int64 triangle vertex indices (empty when the file has no faces).
        comments: header comment lines.
    """

    vertex: np.ndarray
    faces: np.ndarray
    comments: list[str] = field(default_factory=list)

    @property
    def points(self) -> np.ndarray:
        """(V, 3) float64 vertex positions."""
        return np.stack([self.vertex["x"], self.vertex["y"], self.vertex["z"]], axis=1).astype(np.float64)

    @property
    def colors(self) -> np.ndarray | None:
        """(V, 3) uint8 vertex colours, or None when the file has none."""
        names = self.vertex.dtype.names or ()
        if not {"red", "green", "blue"} <= set(names):
            return None
        return np.stack([self.vertex["red"], self.vertex["green"], self.vertex["blue"]], axis=1).astype(np.uint8)


def read_ply(source: str | os.PathLike | bytes, name: str | None = None) -> PlyData:
    """Returns the vertices and triangles of a PLY file (binary little/big-endian or ASCII).

    Polygons other than triangles are triangulated as trimesh triangulates them
    (``trimesh.geometry.triangulate_quads``), so ``faces`` matches ``trimesh.load(...,
    process=False).faces``.

    Args:
        source: a path or the file's bytes.
        name: what errors call the file (default: the path, else "PLY data").

    Raises:
        PlyError: not a PLY file, a bad header, a truncated or inconsistent body, or binary
            faces of mixed polygon sizes (which trimesh's reader cannot read); names the file.
    """
    if isinstance(source, bytes | bytearray | memoryview):
        label, raw = name or "PLY data", bytes(source)
    else:
        label = name or str(source)
        try:
            raw = Path(source).read_bytes()
        except OSError as exc:
            raise PlyError(f"{label}: cannot read ({exc.strerror or exc})") from None
    try:
        return _read(raw)
    except PlyError as exc:
        raise PlyError(f"{label}: {exc}") from None
    except (ValueError, KeyError, IndexError, TypeError, AttributeError) as exc:
        # what trimesh's parser or numpy raise on a malformed header or body
        raise PlyError(f"{label}: malformed or truncated PLY ({type(exc).__name__}: {exc})") from None


def _read(raw: bytes) -> PlyData:
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise PlyError("not a PLY file (no 'ply' magic or no end_header)")
    comments = []
    for line in raw[:end].decode("ascii", "replace").splitlines():
        word, _, rest = line.strip().partition(" ")
        if word in ("comment", "obj_info"):
            comments.append(rest)
    # fix_texture=False keeps the file's vertices (no split by UV): callers index them
    # imported where a PLY is read: trimesh takes most of a second to import, and a start reads none
    from trimesh.exchange.ply import load_ply

    loaded = load_ply(io.BytesIO(raw), fix_texture=False, skip_materials=True)
    elements = loaded["metadata"]["_ply_raw"]
    for key, element in elements.items():
        got = _length(element.get("data"))
        if element["length"] and got != element["length"]:
            raise PlyError(f"element {key!r} declares {element['length']} rows, the body holds {got}")
    if "vertex" not in elements:
        raise PlyError("no vertex element")
    vertex = _structured(elements["vertex"])
    if not {"x", "y", "z"} <= set(vertex.dtype.names or ()):
        raise PlyError(f"the vertex element has no x, y, z (properties: {list(vertex.dtype.names or ())})")
    faces = loaded.get("faces")
    if faces is None or len(faces) == 0:
        return PlyData(vertex=vertex, faces=np.zeros((0, 3), np.int64), comments=comments)
    _check_binary_list_sizes(elements["face"])
    if np.ndim(faces) != 2 or np.shape(faces)[1] != 3:
        from trimesh.geometry import triangulate_quads

        faces = triangulate_quads(faces)
    return PlyData(vertex=vertex, faces=np.asarray(faces, np.int64).reshape(-1, 3), comments=comments)


def _length(data) -> int:
    if data is None:
        return 0
    if isinstance(data, dict):
        return min((len(v) for v in data.values()), default=0)
    return len(data)


def _check_binary_list_sizes(face: dict) -> None:
    """trimesh reads a binary list property at the size of its first row: a file whose rows
    differ would be misread, so every row's count must equal that size."""
    data = face["data"]
    if not isinstance(data, np.ndarray) or not data.dtype.names:
        return  # ASCII: trimesh reads rows of any size
    for name in data.dtype.names:
        sub = data.dtype[name]
        if sub.names and len(sub.names) == 2 and sub[sub.names[1]].shape:
            counts = data[name][sub.names[0]]
            if counts.size and np.any(counts != sub[sub.names[1]].shape[0]):
                raise PlyError(f"face property {name!r} mixes list sizes in a binary body, "
                               "which trimesh's reader does not read")


def _structured(element: dict) -> np.ndarray:
    """The scalar properties of a trimesh PLY element as one structured (n,) native-endian array."""
    data = element.get("data")
    if isinstance(data, np.ndarray) and data.dtype.names:  # binary: one structured array
        columns = {n: data[n] for n in data.dtype.names if data.dtype[n].shape == () and data.dtype[n].names is None}
    elif isinstance(data, dict):  # ASCII: a column per property, (n, 1) or (n,)
        columns = {n: np.asarray(v).reshape(len(v), -1)[:, 0] for n, v in data.items()
                   if "$LIST" not in element["properties"][n] and np.asarray(v).dtype != object}
    else:  # an element of no rows
        columns = {n: np.zeros(0, np.dtype(t)) for n, t in element["properties"].items() if "$LIST" not in t}
    out = np.zeros(_length(columns) if columns else element["length"],
                   dtype=[(n, v.dtype.newbyteorder("=")) for n, v in columns.items()])
    for n, v in columns.items():
        out[n] = v
    return out


def write_ply(
    path: str | os.PathLike,
    points: np.ndarray,
    faces: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    labels: np.ndarray | None = None,
) -> None:
    """Writes a binary little-endian PLY in the ScanNet layout, atomically.

    Args:
        path: output file.
        points: (V, 3) positions (stored float32).
        faces: (F, 3) triangle indices (stored as ``list uchar int``), or None.
        colors: (V, 3) or (V, 4) uint8 colours (alpha 255 added), or None.
        labels: (V,) uint16 labels (the ``.labels.ply`` layout), or None.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
    if labels is not None:
        fields += [("label", "<u2")]
    vertex = np.zeros(len(pts), dtype=fields)
    vertex["x"], vertex["y"], vertex["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if colors is not None:
        c = np.asarray(colors, dtype=np.uint8).reshape(len(pts), -1)
        vertex["red"], vertex["green"], vertex["blue"] = c[:, 0], c[:, 1], c[:, 2]
        vertex["alpha"] = c[:, 3] if c.shape[1] > 3 else 255
    if labels is not None:
        vertex["label"] = np.asarray(labels, dtype=np.uint16).reshape(len(pts))
    f = np.zeros((0, 3), dtype=np.int64) if faces is None else np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    lines = ["ply", "format binary_little_endian 1.0", f"element vertex {len(pts)}"]
    names = {"<f4": "float", "u1": "uchar", "<u2": "ushort"}
    lines += [f"property {names[t]} {n}" for n, t in fields]
    if faces is not None:
        lines += [f"element face {len(f)}", "property list uchar int vertex_indices"]
    lines.append("end_header")
    tri = np.zeros(len(f), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    tri["n"] = 3
    tri["v"] = f
    with atomic_write(path) as handle:
        handle.write(("\n".join(lines) + "\n").encode("ascii"))
        handle.write(vertex.tobytes())
        if faces is not None:
            handle.write(tri.tobytes())
