"""ShapeNet catalogs: walk a ShapeNetCore v1 or v2 folder into CAD entries with category names.

Layouts (METHOD.md section 7):
- v2: ``<root>/<synset>/<model_id>/models/model_normalized.obj``
- v1: ``<root>/<synset>/<model_id>/model.obj``

Category names come from the bundled ``shapenet_synsets.json`` (the 55 ShapeNetCore
categories); a ``taxonomy.json`` (list of {synsetId, name, children}) at the root, when
present, names the synsets outside those 55.
"""

from __future__ import annotations

import functools
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_SYNSET_RE = re.compile(r"^\d{8}$")
V2_MESH = Path("models") / "model_normalized.obj"
V1_MESH = Path("model.obj")
_MESH_NAMES = (str(V2_MESH), str(V1_MESH))  # what read_catalog looks for, v2 first
SIZE_SIDECAR = "model_normalized.params.json"
"""The file beside a v2 mesh whose ``metric_extents`` field gives the CAD's real-world size
(the procedural generator writes it; any catalog may add one)."""


@dataclass(frozen=True)
class CadEntry:
    """One CAD model of a catalog.

    Attributes:
        cad_id: ``"<synset>/<model_id>"``.
        synset: 8-digit WordNet synset id of the category.
        model_id: the model folder name.
        category: short category name (``"chair"``), or the synset id when unknown.
        mesh_path: path of the OBJ file.
    """

    cad_id: str
    synset: str
    model_id: str
    category: str
    mesh_path: Path

    @property
    def model_dir(self) -> Path:
        """The model's folder ``<root>/<synset>/<model_id>``."""
        parent = self.mesh_path.parent
        return parent.parent if parent.name == "models" else parent

    @property
    def solid_binvox_path(self) -> Path:
        """Where ShapeNet v2 keeps the solid binvox of this model (may not exist)."""
        return self.model_dir / "models" / "model_normalized.solid.binvox"


@functools.lru_cache(maxsize=1)
def _bundled() -> tuple[dict[str, str], dict[str, str]]:
    """Returns ({synset: name}, {lower-case name or alias: synset}) of the bundled table."""
    path = Path(__file__).with_name("shapenet_synsets.json")
    table = json.loads(path.read_text(encoding="utf-8"))["synsets"]
    names = {s: v["name"] for s, v in table.items()}
    lookup: dict[str, str] = {}
    for synset, entry in table.items():
        for alias in entry.get("aliases", []):
            lookup.setdefault(alias.lower(), synset)
    for synset, name in names.items():
        lookup[name.lower()] = synset  # names win over aliases
    return names, lookup


def read_taxonomy(path: str | os.PathLike) -> dict[str, str]:
    """Returns {synset: short name} from a ShapeNet ``taxonomy.json``.

    The short name is the first comma-separated word of the taxonomy name
    (``"chair"`` from ``"chair"``, ``"airplane"`` from ``"airplane,aeroplane,plane"``).
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read taxonomy {p}: {exc}") from exc
    if not isinstance(data, list):
        raise ValueError(f"taxonomy {p} must be a list of {{synsetId, name}} entries")
    out: dict[str, str] = {}
    for entry in data:
        if isinstance(entry, dict) and "synsetId" in entry and "name" in entry:
            out[str(entry["synsetId"])] = str(entry["name"]).split(",")[0].strip()
    return out


def write_taxonomy(path: str | os.PathLike, entries: list[dict]) -> None:
    """Writes a ShapeNet ``taxonomy.json`` ({synsetId, name, children, numInstances} entries),
    atomically, with the permissions of a plain write (the model files beside it)."""
    from cadret.atomic import SHARED, write_text_atomic

    write_text_atomic(Path(path), json.dumps(entries, indent=1) + "\n", permissions=SHARED)


def write_catalog_manifest(path: str | os.PathLike, catalog: dict) -> None:
    """Writes a database's ``catalog.json`` manifest (generator, counts, per-model hashes),
    atomically; ``read_catalog`` reads the folder layout and never needs it."""
    from cadret.atomic import SHARED, write_text_atomic

    write_text_atomic(Path(path), json.dumps(catalog, indent=1) + "\n", permissions=SHARED)


def synset_name(synset: str, taxonomy: dict[str, str] | None = None) -> str:
    """Returns the short category name of a synset.

    The bundled names of the 55 ShapeNetCore categories win, so that a category is spelled
    the same whether or not a taxonomy is present (the taxonomy would say "ashcan" for the
    trash bin); ``taxonomy`` names every other synset (ShapeNet sub-categories, v1 extras).

    Raises:
        ValueError: the synset is in neither table.
    """
    names, _ = _bundled()
    if synset in names:
        return names[synset]
    if taxonomy and synset in taxonomy:
        return taxonomy[synset]
    raise ValueError(f"unknown ShapeNet synset `synset`={synset!r}")


def resolve_category(name_or_synset: str) -> str:
    """Returns the synset id of a category given by synset id, name or alias (case-insensitive).

    >>> resolve_category("Chair"), resolve_category("couch"), resolve_category("04379243")
    ('03001627', '04256520', '04379243')
    """
    key = str(name_or_synset).strip()
    names, lookup = _bundled()
    if key in names:
        return key
    if key.lower() in lookup:
        return lookup[key.lower()]
    if _SYNSET_RE.match(key):
        return key  # an 8-digit synset outside the 55 core categories is still a valid id
    raise ValueError(f"unknown category {name_or_synset!r}: not a ShapeNet synset id, name or alias")


def read_catalog(root: str | os.PathLike) -> list[CadEntry]:
    """Returns the CAD entries of a ShapeNet v1 or v2 folder, sorted by ``cad_id``.

    A model folder counts when it holds ``models/model_normalized.obj`` (v2) or ``model.obj``
    (v1); other folders and files are ignored.

    Raises:
        FileNotFoundError: ``root`` is not a folder.
    """
    base = Path(root)
    if not base.is_dir():
        raise FileNotFoundError(f"ShapeNet folder {base} does not exist")
    taxonomy_path = base / "taxonomy.json"
    taxonomy = read_taxonomy(taxonomy_path) if taxonomy_path.is_file() else None
    entries: list[CadEntry] = []
    # os.scandir: a folder entry knows whether it is a folder without a stat (a warm start
    # lists the 3,049 default CADs in 0.1 s instead of 0.2 s); only each mesh is stat'ed
    with os.scandir(base) as synset_dirs:
        synsets = [d for d in synset_dirs if _SYNSET_RE.match(d.name) and d.is_dir()]
    for synset_dir in synsets:
        synset = synset_dir.name
        try:
            category = synset_name(synset, taxonomy)
        except ValueError:
            category = synset
        with os.scandir(synset_dir.path) as model_dirs:
            models = [(d.name, d.path) for d in model_dirs if d.is_dir()]
        for name, folder in models:
            for rel in _MESH_NAMES:
                mesh = os.path.join(folder, rel)
                if os.path.isfile(mesh):
                    entries.append(CadEntry(f"{synset}/{name}", synset, name, category, Path(mesh)))
                    break
    entries.sort(key=lambda e: e.cad_id)
    return entries


def read_metric_extents(mesh_path: str | os.PathLike) -> tuple[float, float, float] | None:
    """Returns a CAD's real-world box size in metres, [x, y (up), z] of its normalised frame,
    from the ``metric_extents`` field of the ``SIZE_SIDECAR`` beside its mesh; None when the
    file or the field is absent, or is not three finite numbers > 0 (ShapeNetCore gives no
    sizes: such a CAD's size is unknown, not an error). Read at index build, not per query."""
    path = Path(mesh_path).with_name(SIZE_SIDECAR)
    try:
        value = json.loads(path.read_text(encoding="utf-8")).get("metric_extents")
    except (OSError, ValueError, AttributeError):
        return None
    if not isinstance(value, list) or len(value) != 3:
        return None
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        return None
    if not all(v > 0 and v < float("inf") for v in out):
        return None
    return out  # type: ignore[return-value]


def read_metric_extents_of(entries) -> np.ndarray:
    """(C, 3) the real sizes of catalog ``entries`` (``read_metric_extents``), NaN rows where none."""
    out = np.full((len(entries), 3), np.nan)
    for i, e in enumerate(entries):
        size = read_metric_extents(e.mesh_path)
        if size is not None:
            out[i] = size
    return out


def model_folder(mesh_path: str | os.PathLike) -> Path:
    """Returns the folder of the model a catalog mesh belongs to: ``<synset>/<model_id>`` (the
    v2 ``models/`` folder's parent, the v1 mesh's own folder); its MTL and textures live there."""
    parent = Path(mesh_path).parent
    return parent.parent if parent.name == "models" else parent


def load_cad_scene(mesh_path: str | os.PathLike, within: str | os.PathLike | None = None,
                   files: list[Path] | None = None):
    """Returns a catalog mesh as a ``trimesh.Scene`` with its materials: the OBJ's MTL and
    texture images (real ShapeNet: ``models/model_normalized.mtl``, ``images/texture*.jpg``).

    Every file the OBJ and MTL reference is resolved (links followed) and read only when it lies
    inside ``within`` (default: the model's folder, ``model_folder``); a reference outside it is
    left out, as a missing file is, and the mesh loads without that material. Vertices stay in
    file order and in the file's frame (the normalised CAD frame of ShapeNet v2). ``files``, when
    given, receives the resolved path of every file read besides the mesh (MTL, textures).

    Raises:
        MeshLoadError: the file is missing, unreadable, or holds no triangle.
    """
    import trimesh
    from trimesh.resolvers import FilePathResolver

    from geometry import MeshLoadError

    path = Path(mesh_path)
    root = Path(within if within is not None else model_folder(path)).resolve()

    class _Contained(FilePathResolver):
        # names resolve against the OBJ's folder, but only files under `root` are read
        def absolute(self, name: str) -> Path:
            target = (Path(self.parent).resolve() / name.strip()).resolve()
            if not target.is_relative_to(root):
                raise ValueError(f"{name!r} lies outside the model folder")
            return target

        def get(self, name: str) -> bytes:
            target = self.absolute(name)  # at its path from the OBJ's folder, nowhere else
            data = target.read_bytes()
            if files is not None:
                files.append(target)
            return data

    if not path.is_file():
        raise MeshLoadError(path, "no such file")
    try:
        with open(path, "rb") as f:
            scene = trimesh.load_scene(f, file_type=path.suffix.lstrip(".").lower() or "obj",
                                       resolver=_Contained(str(path.parent), allow_anywhere=True),
                                       process=False)
    except Exception as exc:  # trimesh raises many types (ValueError, KeyError, IndexError, ...)
        raise MeshLoadError(path, f"{type(exc).__name__}: {exc}") from exc
    if not any(isinstance(g, trimesh.Trimesh) and len(g.faces) for g in scene.geometry.values()):
        raise MeshLoadError(path, "no triangle geometry in the file")
    return scene
