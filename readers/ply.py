"""A small PLY reader/writer for the ScanNet meshes (numpy structured dtypes, no per-vertex Python).

Reads binary little/big-endian and ASCII PLY with scalar vertex properties and a face list
property. Triangle-only face lists (the ScanNet case) are read in one ``np.frombuffer``; mixed
polygon sizes fall back to a loop and are fan-triangulated.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cadret.atomic import atomic_write

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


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


def read_ply(path: str | os.PathLike) -> PlyData:
    """Returns the vertices and triangles of a PLY file.

    Raises:
        PlyError: bad header, unsupported layout or truncated body (names the file).
    """
    p = Path(path)
    raw = p.read_bytes()
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise PlyError(f"{p}: not a PLY file")
    body_start = raw.index(b"\n", end) + 1
    header = raw[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    comments: list[str] = []
    elements: list[dict] = []
    for line in header[1:]:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] in ("comment", "obj_info"):
            comments.append(line[len(parts[0]) + 1 :])
        elif parts[0] == "element":
            elements.append({"name": parts[1], "count": int(parts[2]), "props": []})
        elif parts[0] == "property":
            if not elements:
                raise PlyError(f"{p}: property before any element")
            if parts[1] == "list":
                elements[-1]["props"].append(("list", parts[4], _TYPES[parts[2]], _TYPES[parts[3]]))
            else:
                if parts[1] not in _TYPES:
                    raise PlyError(f"{p}: unknown property type {parts[1]!r}")
                elements[-1]["props"].append(("scalar", parts[2], _TYPES[parts[1]]))
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise PlyError(f"{p}: unsupported format {fmt!r}")
    if fmt == "ascii":
        return _read_ascii(p, raw[body_start:], elements, comments)
    endian = "<" if fmt == "binary_little_endian" else ">"
    offset = body_start
    vertex = np.zeros(0, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    faces = np.zeros((0, 3), dtype=np.int64)
    try:
        for el in elements:
            if all(kind == "scalar" for kind, *_ in el["props"]):
                dtype = np.dtype([(name, endian + t) for _, name, t in el["props"]])
                arr = np.frombuffer(raw, dtype=dtype, count=el["count"], offset=offset)
                offset += dtype.itemsize * el["count"]
                if el["name"] == "vertex":
                    vertex = arr
            elif el["name"] == "face" and len(el["props"]) == 1:
                _, _, count_t, index_t = el["props"][0]
                faces, offset = _read_binary_faces(p, raw, offset, el["count"], endian + count_t, endian + index_t)
            else:
                raise PlyError(f"{p}: unsupported element {el['name']!r} with list properties")
    except ValueError as exc:
        if isinstance(exc, PlyError):
            raise
        raise PlyError(f"{p}: truncated or inconsistent body ({exc})") from exc
    return PlyData(vertex=vertex, faces=faces, comments=comments)


def _read_binary_faces(p, raw, offset, count, count_t, index_t):
    """Returns ((F, 3) int64 triangles, new offset) of a binary face list."""
    if count == 0:
        return np.zeros((0, 3), dtype=np.int64), offset
    tri = np.dtype([("n", count_t), ("v", index_t, (3,))])
    if offset + tri.itemsize * count <= len(raw):
        arr = np.frombuffer(raw, dtype=tri, count=count, offset=offset)
        if np.all(arr["n"] == 3):
            return arr["v"].astype(np.int64), offset + tri.itemsize * count
    # polygons of mixed sizes: walk them, fan-triangulate
    csize, isize = np.dtype(count_t).itemsize, np.dtype(index_t).itemsize
    out = []
    for _ in range(count):
        n = int(np.frombuffer(raw, dtype=count_t, count=1, offset=offset)[0])
        offset += csize
        idx = np.frombuffer(raw, dtype=index_t, count=n, offset=offset).astype(np.int64)
        offset += isize * n
        out.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, n - 1))
    return np.asarray(out, dtype=np.int64).reshape(-1, 3), offset


def _read_ascii(p, body: bytes, elements, comments) -> PlyData:
    tokens = body.decode("ascii", errors="replace").split()
    pos = 0
    vertex = np.zeros(0, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    faces: list[list[int]] = []
    try:
        for el in elements:
            if all(kind == "scalar" for kind, *_ in el["props"]):
                k = len(el["props"])
                vals = np.asarray(tokens[pos : pos + k * el["count"]], dtype=np.float64).reshape(el["count"], k)
                pos += k * el["count"]
                dtype = np.dtype([(name, t) for _, name, t in el["props"]])
                arr = np.zeros(el["count"], dtype=dtype)
                for j, (_, name, _) in enumerate(el["props"]):
                    arr[name] = vals[:, j]
                if el["name"] == "vertex":
                    vertex = arr
            else:
                for _ in range(el["count"]):
                    n = int(tokens[pos])
                    idx = [int(t) for t in tokens[pos + 1 : pos + 1 + n]]
                    pos += 1 + n
                    if el["name"] == "face":
                        faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, n - 1))
    except (ValueError, IndexError) as exc:
        raise PlyError(f"{p}: truncated or malformed ASCII body ({exc})") from exc
    return PlyData(vertex=vertex, faces=np.asarray(faces, dtype=np.int64).reshape(-1, 3), comments=comments)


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
