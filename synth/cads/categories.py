"""The 18 categories of the procedural database: synsets, names, real sizes, proportions.

``size_m`` gives the real-world extents range of the category's models in metres,
``((w_lo, w_hi), (h_lo, h_hi), (d_lo, d_hi))`` for width (x), height (y) and depth (z), as
produced by the families (the min / max over 2,000 samples per category, widened by 3 %;
checked by ``tests/synth/test_cads.py``). The scan
simulator can scale a normalised model back to metres with ``params["metric_extents"]``
(exact for that model) or draw a size inside ``size_m``.

``share`` is the category's share of the default database, after the category proportions of
Scan2CAD's 3,049 CADs (many chairs, tables and cabinets; the rare classes small).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Category:
    """One CAD category: ShapeNet synset id, short name, real-world size range, share."""

    synset: str
    name: str
    size_m: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    share: float


_TABLE: tuple[Category, ...] = (
    Category("03001627", "chair", ((0.29, 1.05), (0.42, 1.45), (0.29, 1.13)), 0.300),
    Category("04379243", "table", ((0.58, 2.67), (0.31, 1.09), (0.38, 2.18)), 0.200),
    Category("02933112", "cabinet", ((0.34, 2.33), (0.43, 2.27), (0.33, 0.74)), 0.120),
    Category("02871439", "bookshelf", ((0.40, 1.86), (0.68, 2.28), (0.11, 0.52)), 0.055),
    Category("04256520", "sofa", ((1.16, 3.13), (0.65, 0.98), (0.72, 1.89)), 0.050),
    Category("02747177", "trash bin", ((0.23, 0.65), (0.29, 1.14), (0.13, 0.86)), 0.045),
    Category("03211117", "display", ((0.34, 1.65), (0.24, 1.09), (0.05, 0.78)), 0.040),
    Category("02818832", "bed", ((0.87, 2.24), (0.30, 2.27), (1.84, 2.45)), 0.030),
    Category("02808440", "bathtub", ((0.67, 1.55), (0.43, 1.01), (1.16, 1.94)), 0.025),
    Category("03337140", "file cabinet", ((0.36, 1.24), (0.53, 1.50), (0.42, 0.80)), 0.020),
    Category("03636649", "lamp", ((0.11, 0.65), (0.20, 2.21), (0.23, 2.03)), 0.025),
    Category("04004475", "printer", ((0.34, 0.92), (0.11, 1.37), (0.24, 0.71)), 0.012),
    Category("02773838", "bag", ((0.25, 0.77), (0.27, 1.34), (0.09, 0.42)), 0.010),
    Category("03761084", "microwave", ((0.40, 0.81), (0.20, 0.48), (0.28, 0.61)), 0.010),
    Category("04330267", "stove", ((0.36, 1.06), (0.83, 2.19), (0.37, 0.78)), 0.007),
    Category("04554684", "washer", ((0.56, 0.73), (0.79, 1.97), (0.53, 0.77)), 0.007),
    Category("02801938", "basket", ((0.23, 0.88), (0.05, 0.79), (0.14, 0.67)), 0.012),
    Category("03991062", "pot", ((0.13, 1.48), (0.06, 1.51), (0.13, 0.79)), 0.012),
)

# synset -> Category, in the default (share) order
CATEGORIES: dict[str, Category] = {c.synset: c for c in _TABLE}


def _norm(name: str) -> str:
    return "".join(ch for ch in name.lower() if ch.isalnum())


_BY_NAME = {_norm(c.name): c.synset for c in _TABLE}
_BY_NAME.update({"trashcan": "02747177", "ashcan": "02747177", "monitor": "03211117", "tv": "03211117",
                 "filecabinet": "03337140", "filingcabinet": "03337140", "couch": "04256520",
                 "flowerpot": "03991062", "range": "04330267", "washingmachine": "04554684"})


def resolve(category: str) -> str:
    """Returns the synset id of a category given by synset id or name (case-insensitive).

    >>> resolve("Trash Bin")
    '02747177'
    """
    if not isinstance(category, str):
        raise ValueError(f"category: expected a synset id or name, got {category!r}")
    if category in CATEGORIES:
        return category
    key = _norm(category)
    if key in _BY_NAME:
        return _BY_NAME[key]
    known = ", ".join(f"{c.name} ({c.synset})" for c in _TABLE)
    raise ValueError(f"category: unknown category {category!r}; known: {known}")


def allocate(count: int, synsets: list[str] | None = None, minimum: int = 15) -> dict[str, int]:
    """Returns models per synset: ``count`` split by share (largest remainder), with at least
    ``min(minimum, count // n)`` per category so rare classes are never empty.

    >>> sum(allocate(3049).values()), allocate(3049)["03001627"] > allocate(3049)["04379243"]
    (3049, True)
    """
    if isinstance(count, bool) or not isinstance(count, int) or count <= 0:
        raise ValueError(f"count: must be a positive integer, got {count!r}")
    keys = list(CATEGORIES) if synsets is None else list(dict.fromkeys(synsets))
    if not keys:
        raise ValueError("categories: at least one category is needed")
    floor_n = min(minimum, count // len(keys))
    rest = count - floor_n * len(keys)
    shares = [CATEGORIES[k].share for k in keys]
    total = sum(shares)
    exact = [rest * s / total for s in shares]
    base = [int(e) for e in exact]
    left = rest - sum(base)
    # largest remainders first; ties broken by table order for determinism
    order = sorted(range(len(keys)), key=lambda i: (-(exact[i] - base[i]), i))
    for i in order[:left]:
        base[i] += 1
    return {k: floor_n + b for k, b in zip(keys, base, strict=True)}
