"""A check on real data: retrieval for the instances of the real ScanNet scene0000_00.

For every annotated instance of the scene (``readers.scannet.read_scene``, axis-aligned with
the scene's ``axisAlignment`` — absent from the shipped ``scene0000_00.txt``, so it is read at
run time from ``realdata/SOURCES.md``) whose ScanNet label maps to a category of the CAD
database, the crop in its up-aligned box is voxelised exactly as the synthetic crops are
(``geometry.crop_mesh_points`` + ``geometry.voxelize_points``), embedded with the checkpoint
and searched in the default database plus the 6 real ShapeNet models of ``realdata``.

ScanNet raw labels map to ShapeNet synsets through the ``ShapeNetCore55`` / ``synsetoffset``
columns of ``scannetv2-labels.combined.tsv`` (read at run time); instances without a synset, or
whose synset has no CAD in the database, are listed but not scored. Reported: the category
agreement of the top-1 retrieval with the mapped ScanNet label (and within the top 5), how
often a real ShapeNet model is retrieved, and pictures (query crop, top-5 CADs). Graded too,
since 20 scored instances make top-1 agreement a coarse count: the rank of the first CAD of the
right category within the first ``depth`` (its mean reciprocal, ``category_mrr``) and the share of
the right category in the top 10 and in the whole depth (``category_share_top10``, ``_depth``).
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

SCENE = "scene0000_00"
DEPTH = 50
"""Ranked CADs kept per instance for the graded figures by default (a rank beyond counts 0 in the MRR)."""


def default_realdata() -> Path:
    """Returns ``../shared/realdata`` from the repository root."""
    return Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


def axis_alignment_from_sources(path: Path) -> np.ndarray:
    """Returns the (4, 4) axisAlignment of scene0000_00 quoted in ``SOURCES.md``.

    Raises ``ValueError`` when the file has no 16-number matrix after the word axisAlignment.
    """
    text = Path(path).read_text(encoding="utf-8")
    num = r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?"
    for match in re.finditer(r"axisAlignment", text):
        found = re.search(rf"`((?:{num}\s+){{15}}{num})`", text[match.end():])
        if found:
            return np.array([float(v) for v in found.group(1).split()]).reshape(4, 4)
    raise ValueError(f"{path}: no axisAlignment matrix (16 numbers in backquotes) found")


def map_label(label: str, labels: dict[str, str]) -> str | None:
    """Returns the synset of a raw label; falls back to a spelling without spaces ("trashcan").

    >>> map_label("trashcan", {"trash can": "02747177"})
    '02747177'
    """
    if label in labels:
        return labels[label]
    squash = {k.replace(" ", "").lower(): v for k, v in labels.items()}
    return squash.get(label.replace(" ", "").lower())


def category_grades(synsets: list[str], synset: str) -> tuple[int | None, float, float]:
    """Returns the 1-based rank of the first of ``synsets`` (an instance's ranked CAD categories)
    equal to ``synset`` (None when absent), and the share of ``synset`` in the first 10 and in all.

    >>> category_grades(["a", "b", "b", "a"], "b")
    (2, 0.5, 0.5)
    """
    rank = next((i + 1 for i, s in enumerate(synsets) if s == synset), None)

    def share(top):
        return (sum(s == synset for s in top) / len(top)) if top else 0.0
    return rank, share(synsets[:10]), share(synsets)


@dataclass
class RealQuery:
    """One scene instance prepared for retrieval: label, mapped synset (or None), grid, scale."""

    object_id: int
    label: str
    synset: str | None
    occupancy: np.ndarray
    scale: np.ndarray
    points: int
    size: float = float("nan")  # the box diagonal in metres


CROPS = ("box", "instance")


def instance_mesh(vertices: np.ndarray, faces: np.ndarray, vertex_indices: np.ndarray) -> SimpleNamespace:
    """Returns the part of the mesh whose faces have all three vertices in the instance."""
    from geometry.mesh import faces_within

    inside = np.zeros(len(vertices), dtype=bool)
    inside[vertex_indices] = True
    return SimpleNamespace(vertices=vertices, faces=faces_within(faces, inside))


def scene_queries(realdata: Path, resolution: int = 32, crop: str = "box") -> tuple[list[RealQuery], dict]:
    """Returns the prepared instances of scene0000_00 and facts about the scene.

    ``crop`` "box": every surface in the instance's box, neighbours included (what a box cut out
    of a scan holds); "instance": only the instance's own faces (a segmented object)."""
    if crop not in CROPS:
        raise ValueError(f"`crop` must be one of {CROPS}, got {crop!r}")
    from geometry import GridSpec, crop_mesh_points, voxelize_points
    from geometry.crop import CROP_SAMPLE_DENSITY
    from readers.scannet import read_label_map, read_scene

    scene_dir = realdata / "scannet" / SCENE
    align = axis_alignment_from_sources(realdata / "SOURCES.md")
    scene = read_scene(scene_dir, axis_alignment=align)
    labels = read_label_map(realdata / "scannet" / "meta" / "scannetv2-labels.combined.tsv")
    spec = GridSpec(resolution=resolution)
    mesh = SimpleNamespace(vertices=np.asarray(scene.vertices), faces=np.asarray(scene.faces))
    out = []
    for inst in scene.instances:
        label, box = inst.label, inst.box
        source = mesh if crop == "box" else instance_mesh(mesh.vertices, mesh.faces, inst.vertex_indices)
        pts = crop_mesh_points(source, box, spec, density=CROP_SAMPLE_DENSITY, seed=0)
        grid = voxelize_points(pts, box.extents, spec)
        out.append(RealQuery(
            object_id=inst.object_id, label=label,
            synset=map_label(label, labels), occupancy=np.asarray(grid.occupancy, dtype=bool),
            scale=np.asarray(grid.scale, dtype=np.float32), points=len(pts),
            size=float(np.linalg.norm(box.extents)),
        ))
    return out, {"scene": SCENE, "axis_alignment": align.tolist(), "instances": len(out), "crop": crop}


def teacher_ranking(q_occ: np.ndarray, q_scale: np.ndarray, databases: list, headings: int, source: str,
                    proxy_cache: Path | None = None, shells: bool = False, depth: int = DEPTH) -> list[np.ndarray]:
    """Returns each query's ``depth`` best CAD rows, best first (over ``databases`` in order) by
    the brute-force proxy, the student's teacher: its best score over ``headings`` quarter turns. A real crop has no
    observed-space mask, so all of its grid counts as observed (F_geo then also penalises CAD
    surface where the scan saw nothing). ``shells``: F_geo compares with the CADs' surface
    shells, not their solids (what the mask would have cut away is mostly their inside)."""
    from evaluation.baselines.proxy_retrieval import query_components
    from geometry.overlap import surface_shell, turn_grid, turn_scale
    from index.rerank import HEADING_TURNS
    from model.proxy import ProxyConfig, ProxyObjects
    from model.proxy.similarity import ProxyCache, combine, compute_features

    config = ProxyConfig()
    descs = []
    for d in databases:  # each database's features cached apart: the default one is shared with training
        cads = ProxyObjects(d.occupancy, d.scale)
        feats = ProxyCache(proxy_cache).features(cads, config, "cads") if proxy_cache else compute_features(cads, config)
        descs.append(feats.desc.astype(np.float32))
    cad_desc = np.concatenate(descs)
    occ = np.concatenate([d.occupancy for d in databases])
    if shells:
        occ = surface_shell(occ)
    scale = np.concatenate([d.scale for d in databases])
    best = np.full((len(q_occ), len(occ)), -np.inf, dtype=np.float32)
    for k in HEADING_TURNS[headings]:
        grids = np.stack([turn_grid(g, k) for g in q_occ])
        scales = np.stack([turn_scale(s, k) for s in q_scale]).astype(np.float32)
        geo, percep, _, _ = query_components(grids, np.ones_like(grids), scales, occ, scale, cad_desc, config)
        best = np.maximum(best, combine({"geometric": geo, "perceptual": percep}, config, source))
    return [row for row in np.argsort(-best, axis=1, kind="stable")[:, :depth]]


def real_database(cads_dir: Path, realdata: Path, voxel_cache: Path | None, resolution: int = 32) -> SimpleNamespace:
    """Returns the database real instances are retrieved from: the CADs of ``cads_dir`` and the
    real ShapeNet models of ``realdata`` (ids prefixed "real:"), as ``ids``, ``categories``,
    ``occupancy``, ``scale``, ``metric_extents`` arrays and the two ``parts`` (``model.data.CadDatabase``)."""
    from model.data import load_cad_database
    from readers.shapenet import read_catalog, read_metric_extents_of

    main = load_cad_database(cads_dir, voxel_cache, resolution=resolution)
    real = load_cad_database(realdata / "shapenet-v2", voxel_cache, resolution=resolution)
    sizes = [read_metric_extents_of(read_catalog(d)) for d in (cads_dir, realdata / "shapenet-v2")]
    return SimpleNamespace(
        ids=list(main.ids) + [f"real:{i}" for i in real.ids],
        categories=np.concatenate([main.categories, real.categories]),
        occupancy=np.concatenate([main.occupancy, real.occupancy]),
        scale=np.concatenate([main.scale, real.scale]), metric_extents=np.concatenate(sizes), parts=(main, real))


def scored_queries(queries: list[RealQuery], categories: np.ndarray) -> list[RealQuery]:
    """The instances whose label maps to a database category and whose crop holds points."""
    known = set(np.asarray(categories).tolist())
    return [q for q in queries if q.synset in known and q.points > 0]


def run_check(checkpoint: Path | None, cads_dir: Path, realdata: Path, voxel_cache: Path | None,
              figures: Path | None = None, headings: int = 4, rerank: int | None = None,
              heading_by: str = "score", box_search: int = 1, cosine_weight: float | None = None,
              crop: str = "box", teacher: str | None = None, proxy_cache: Path | None = None,
              teacher_shells: bool = False, depth: int = DEPTH, excess: float | None = None,
              floor_layers: int | None = None, size_tau: float | None = None,
              size_prior: float | None = None) -> dict:
    """Returns the real-data report (and writes the pictures when ``figures`` is set).

    Retrieval runs the served pipeline (``evaluation.baselines.rerank.ranked_rows``): ``headings``
    quarter turns of each instance box, ``rerank`` candidates re-ranked (default: the service's;
    ``headings=1, rerank=0`` is the learned embedding alone) in ``box_search`` boxes each.
    With ``teacher`` (a proxy source) the brute-force proxy ranks instead (``teacher_ranking``), and
    no checkpoint is read (``teacher_shells``: against the CADs' surface shells). ``crop`` is
    ``scene_queries``'. ``size_tau``: the re-rank's real-size width (None: the service's; 0: off);
    ``size_prior``: the size's weight in choosing the re-ranked candidates (None: the service's;
    0: off)."""
    from evaluation.baselines.rerank import database_index, ranked_rows
    from index.rerank import EXCESS, FLOOR_LAYERS, RERANK, SIZE_PRIOR, SIZE_TAU
    from model.checkpoint import load_checkpoint
    from model.encoder import embed_numpy

    rerank = RERANK if rerank is None else rerank
    excess = EXCESS if excess is None else excess
    floor_layers = FLOOR_LAYERS if floor_layers is None else floor_layers
    if size_tau is not None and not size_tau >= 0:
        raise ValueError(f"`size_tau` must be >= 0 (0: off), got {size_tau!r}")
    size_tau = SIZE_TAU if size_tau is None else (size_tau or None)
    if size_prior is not None and not size_prior >= 0:
        raise ValueError(f"`size_prior` must be >= 0 (0: off), got {size_prior!r}")
    size_prior = SIZE_PRIOR if size_prior is None else float(size_prior)
    if isinstance(floor_layers, bool) or not isinstance(floor_layers, int) or floor_layers < 0:
        raise ValueError(f"`floor_layers` must be an int >= 0, got {floor_layers!r}")
    if depth < 5:
        raise ValueError(f"`graded_depth` must be >= 5 (the top 5 is reported), got {depth}")
    if not (realdata / "scannet" / SCENE).is_dir():
        raise ValueError(f"real data missing: {realdata / 'scannet' / SCENE}")
    if (checkpoint is None) == (teacher is None):
        raise ValueError("give exactly one of `checkpoint` and `teacher`")
    loaded = load_checkpoint(checkpoint) if checkpoint is not None else None
    res = loaded.encoder.config.resolution if loaded is not None else 32
    db = real_database(cads_dir, realdata, voxel_cache, res)
    main, real = db.parts
    ids, cats, occ, scale = db.ids, db.categories, db.occupancy, db.scale
    queries, facts = scene_queries(realdata, res, crop)
    scored = scored_queries(queries, cats)
    q_occ = np.stack([q.occupancy for q in queries])
    q_scale = np.stack([q.scale for q in queries])
    if teacher is not None:
        ranked = teacher_ranking(q_occ, q_scale, [main, real], headings, teacher, proxy_cache, teacher_shells, depth)
    else:
        cad_emb = embed_numpy(loaded.encoder, occ, scale, device="cpu")
        index = database_index(ids, cats, occ, scale, cad_emb, db.metric_extents)
        ranked = [r.rows[:depth] for r, _ in ranked_rows(loaded.encoder, index, q_occ, q_scale, headings, rerank, depth,
                                                   heading_by=heading_by, box_search=box_search,
                                                   cosine_weight=cosine_weight, excess=excess,
                                                   floor_layers=floor_layers,
                                                   sizes=np.array([q.size for q in queries]),
                                                   size_tau=size_tau, size_prior=size_prior)]
    top5 = [r[:5] for r in ranked]
    rows = []
    for i, q in enumerate(queries):
        rank, share, share_all = category_grades([str(cats[j]) for j in ranked[i]], q.synset)
        rows.append({
            "object_id": q.object_id, "label": q.label, "synset": q.synset,
            "scored": q in scored, "points": q.points,
            "top5": [ids[j] for j in top5[i]], "top5_synsets": [str(cats[j]) for j in top5[i]],
            "category_rank": rank, "top10_category_share": share, "depth_category_share": share_all,
        })
    graded = [r for r in rows if r["scored"]]
    hits1 = [r["top5_synsets"][0] == r["synset"] for r in graded]
    hits5 = [r["synset"] in r["top5_synsets"] for r in graded]
    real_hits = sum(any(t.startswith("real:") for t in r["top5"]) for r in rows)
    report = {
        **facts, "checkpoint": None if checkpoint is None else str(checkpoint), "teacher": teacher,
        **({"teacher_shells": teacher_shells} if teacher else {}),
        "cads": str(cads_dir), "database_cads": len(ids), "heading_search": headings,
        **({} if teacher else {"rerank": rerank, "heading_by": heading_by, "box_search": box_search,
                               "cosine_weight": cosine_weight, "excess": excess,
                               "floor_layers": floor_layers, "size_tau": size_tau, "size_prior": size_prior}),
        "real_shapenet_cads": len(real.ids), "scored_instances": len(hits1),
        "category_agreement_top1": float(np.mean(hits1)) if hits1 else None,
        "category_agreement_top5": float(np.mean(hits5)) if hits5 else None,
        "graded_depth": depth,
        "category_mrr": float(np.mean([1.0 / r["category_rank"] if r["category_rank"] else 0.0
                                       for r in graded])) if graded else None,
        "category_share_top10": float(np.mean([r["top10_category_share"] for r in graded])) if graded else None,
        "category_share_depth": float(np.mean([r["depth_category_share"] for r in graded])) if graded else None,
        "queries_with_a_real_shapenet_model_in_top5": int(real_hits),
        "instances": rows,
    }
    if figures is not None:
        from evaluation.figures import retrieval_figure
        from evaluation.report import category_names

        names = category_names(sorted(set(cats.tolist()) | {q.synset for q in scored}))
        pics = []
        for i, q in enumerate(queries):
            if q not in scored:
                continue
            retrieved = [(occ[j], scale[j], ("real " if ids[j].startswith("real:") else "") + names.get(str(cats[j]), str(cats[j])),
                          bool(cats[j] == q.synset)) for j in top5[i]]
            pics.append({"query": (q.occupancy, q.scale), "query_label": f"{q.label} #{q.object_id}",
                         "retrieved": retrieved, "gt": None})
        for start in range(0, len(pics), 8):
            path = Path(figures) / f"real_scannet_{start // 8}.png"
            retrieval_figure(path, pics[start:start + 8], f"ScanNet {SCENE}: top-5 retrievals",
                             legend=("category agrees with the ScanNet label", "category differs"))
            report.setdefault("figures", []).append(str(path))
    return report


def markdown(report: dict) -> str:
    """Returns a markdown summary of the real-data check."""
    a1, a5 = report["category_agreement_top1"], report["category_agreement_top5"]
    lines = [
        f"## Real-data check: ScanNet {report['scene']}", "",
        f"{report['instances'] if isinstance(report['instances'], int) else len(report['instances'])} instances, "
        f"{report['scored_instances']} with a ScanNet label that maps to a database category; database "
        f"{report['database_cads']} CADs ({report['real_shapenet_cads']} real ShapeNet).", "",
        f"Category agreement of the top-1 retrieval with the ScanNet label: "
        f"{'-' if a1 is None else f'{a1:.2f}'}; within the top 5: {'-' if a5 is None else f'{a5:.2f}'}.", "",
        "| id | ScanNet label | top-1 | top-1 category | agrees |", "|---|---|---|---|---|",
    ]
    for r in report["instances"]:
        if r["scored"]:
            lines.append(f"| {r['object_id']} | {r['label']} | {r['top5'][0]} | {r['top5_synsets'][0]} | "
                         f"{'yes' if r['top5_synsets'][0] == r['synset'] else 'no'} |")
    return "\n".join(lines) + "\n"


def run_cli(args) -> int:
    """`cadret evaluate-real`: runs the check and writes JSON (+ markdown, pictures)."""
    from cadret.atomic import write_text_atomic

    realdata = args.realdata or default_realdata()
    report = run_check(args.checkpoint, args.cads, Path(realdata), args.voxel_cache, args.figures,
                       headings=args.heading_search, rerank=args.rerank, heading_by=args.heading_by,
                       box_search=args.box_search, cosine_weight=args.cosine_weight,
                       crop=args.crop, teacher=args.teacher, proxy_cache=args.proxy_cache,
                       teacher_shells=args.teacher_shells, depth=args.graded_depth, excess=args.excess,
                       floor_layers=args.floor_layers, size_tau=args.size_tau,
                       size_prior=args.size_prior)
    report["instances_count"] = len(report["instances"])
    write_text_atomic(args.json, json.dumps(report, indent=1) + "\n")
    if args.markdown:
        write_text_atomic(args.markdown, markdown(report))
    a1 = report["category_agreement_top1"]
    print(f"evaluate-real: {report['scored_instances']} scored instances, top-1 category agreement "
          f"{'-' if a1 is None else f'{a1:.2f}'}; wrote {args.json}", file=sys.stdout)
    return 0
