"""The demo page's bundled sample scene: one small simulated scan and its object boxes.

``write_demo_sample(out)`` simulates one room with the scan simulator's ``tiny`` preset
(``synth.scans.scene.simulate_scene``, seeded, so the same files every time) and writes:

- ``scene.ply``: the fused scan's vertices with their colours (points only, no faces);
- ``full_annotations.json``: the objects' boxes in the Scan2CAD format (one aligned model per
  object, ``catid_cad`` its category), which /retrieve takes as ``{"trs", "bbox", "center"}``.

The files ship under ``service/web/sample/``; regenerate them with
``python -m service.demo_sample --out service/web/sample``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

SAMPLE_SEED = 5  # a room of five categories (table, bookshelf, cabinet, chair, trash bin)
SAMPLE_ID = "sample0000_00"
SAMPLE_CATEGORIES = ("chair", "table", "cabinet", "sofa", "bookshelf", "trash bin")


def write_demo_sample(out: str | Path, seed: int = SAMPLE_SEED) -> dict:
    """Writes ``scene.ply`` and ``full_annotations.json`` into ``out``; returns a summary
    {points, objects: [{synset, extents}]}."""
    from geometry import OrientedBox
    from readers.ply import read_ply, write_ply
    from readers.scan2cad import annotation_for_box, write_annotations
    from synth.scans.presets import PRESETS
    from synth.scans.scene import SceneJob, simulate_scene

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        job = SceneJob(SAMPLE_ID, "test", seed=seed, categories=SAMPLE_CATEGORIES,
                       config=PRESETS["tiny"], boxes="gt", out_dir=tmp)
        result = simulate_scene(job)
        scan = read_ply(Path(tmp) / SAMPLE_ID / f"{SAMPLE_ID}_vh_clean_2.ply")
    write_ply(out / "scene.ply", scan.points, colors=scan.colors)
    models = []
    for rec in result.objects:
        center, extents, rotation = rec["crop_box"]
        box = OrientedBox(np.asarray(center), np.asarray(extents), np.asarray(rotation))
        # the "CAD" box is the unit-diagonal box of the object's proportions: the trs then
        # carries the object's real size, as a Scan2CAD alignment of a normalised CAD does
        unit = np.asarray(extents) / np.linalg.norm(extents)
        models.append(annotation_for_box(box, rec["synset"], f"object{rec['index']}", np.zeros(3), unit))
    identity = {"translation": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0], "scale": [1.0, 1.0, 1.0]}
    write_annotations(out / "full_annotations.json",
                      [{"id_scan": SAMPLE_ID, "trs": identity, "aligned_models": models}])
    return {"points": len(scan.points),
            "objects": [{"synset": r["synset"], "extents": [float(v) for v in r["crop_box"][1]]}
                        for r in result.objects]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "web" / "sample")
    parser.add_argument("--seed", type=int, default=SAMPLE_SEED)
    args = parser.parse_args(argv)
    summary = write_demo_sample(args.out, args.seed)
    print(f"{args.out}: {summary['points']} points, {len(summary['objects'])} objects")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
