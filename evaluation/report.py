"""Evaluation reports: the JSON document and markdown tables in the paper's layout.

JSON (one run = one protocol and box kind)::

    {"protocol", "boxes", "command", "num_queries", "num_cads", "scans", "cads", "checkpoint",
     "methods": {name: {"label", "supervision", "group", "proxy",
                        "metrics": {top1, top5, cat, iou1, iou5, rq, mrr},
                        "per_class": {synset: {..., "count"}}, "class_average": {...},
                        "seconds_per_query", "train_seconds", "notes"}},
     "speed": {"learned_method", "learned_seconds_per_query", "proxy_seconds_per_query", "ratio"}}

Markdown: Table 1/2 of the paper (seen: Top1 Cat IoU1 IoU5 RQ; unseen: Top1 Top5 Cat IoU1
IoU5 MRR), the ablation table, the proxy-retrieval table, per-class Top-1 and IoU tables with
the class average, and the speed comparison. ``python -m evaluation.report A.json B.json``
lays several runs side by side (seen | unseen) as in the paper.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from evaluation.metrics import METRIC_KEYS

SEEN_COLUMNS = ("top1", "cat", "iou1", "iou5", "rq")
UNSEEN_COLUMNS = ("top1", "top5", "cat", "iou1", "iou5", "mrr")
HEADERS = {"top1": "Top1", "top5": "Top5", "cat": "Cat", "iou1": "IoU1", "iou5": "IoU5", "rq": "RQ", "mrr": "MRR", "recall100": "R@100"}
LEARNED_PREFERENCE = ("ours", "topk5", "supervised_triplet", "cnn_class")


def columns_for(protocol: str) -> tuple[str, ...]:
    """Returns the paper's metric columns of a protocol."""
    return SEEN_COLUMNS if protocol == "seen" else UNSEEN_COLUMNS


def category_names(synsets) -> dict[str, str]:
    """Returns {synset: short category name}, the synset itself when unknown."""
    try:
        from readers.shapenet import synset_name
    except ImportError:  # pragma: no cover - readers is part of the product
        return {s: s for s in synsets}
    out = {}
    for s in synsets:
        try:
            out[s] = synset_name(s)
        except (KeyError, ValueError):
            out[s] = s
    return out


def speed_summary(methods: dict) -> dict | None:
    """Returns the learned-vs-proxy speed comparison measured in the same run, when both ran."""
    proxy = methods.get("proxy_combined")
    learned = next((n for n in LEARNED_PREFERENCE if n in methods), None)
    if proxy is None or learned is None:
        return None
    lq, pq = methods[learned]["seconds_per_query"], proxy["seconds_per_query"]
    return {
        "learned_method": learned,
        "learned_seconds_per_query": lq,
        "proxy_seconds_per_query": pq,
        "ratio": pq / lq if lq > 0 else None,
    }


def build_document(results: dict, meta: dict) -> dict:
    """Returns the JSON document of a run (``runner.run`` results + metadata)."""
    methods = {name: {k: v for k, v in r.items() if not k.startswith("_")} for name, r in results.items()}
    return {**meta, "methods": methods, "speed": speed_summary(methods)}


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def main_table(doc: dict, group: str = "main") -> list[str]:
    """Returns the paper's Table 1 (or 2, for predicted boxes) rows of one run."""
    cols = columns_for(doc["protocol"])
    rows = [
        [m["label"]] + [_fmt(m["metrics"][c]) for c in cols]
        for m in doc["methods"].values()
        if m["group"] == group
    ]
    return _table(["Method"] + [HEADERS[c] for c in cols], rows)


def ablation_table(doc: dict) -> list[str]:
    """Returns the ablation table (method, proxy metric, metrics) of one run."""
    cols = columns_for(doc["protocol"])
    rows = []
    for name, m in doc["methods"].items():
        if m["group"] == "ablation" or name == "ours":
            label = "Ours (checkpoint): listwise on proxy-neighbour batches" if name == "ours" else m["label"]
            rows.append([label, m["proxy"]] + [_fmt(m["metrics"][c]) for c in cols])
    return _table(["Method", "Proxy Metric"] + [HEADERS[c] for c in cols], rows)


def proxy_table(doc: dict) -> list[str]:
    """Returns the proxy-as-retrieval table with the time per query."""
    cols = UNSEEN_COLUMNS
    rows = [
        [m["proxy"]] + [_fmt(m["metrics"][c]) for c in cols] + [f"{m['seconds_per_query'] * 1e3:.1f}"]
        for m in doc["methods"].values()
        if m["group"] == "proxy"
    ]
    return _table(["Proxy metric"] + [HEADERS[c] for c in cols] + ["ms / query"], rows)


def all_metrics_table(doc: dict) -> list[str]:
    """Returns every metric of every method, with query time and training time."""
    rows = [
        [m["label"] + (f" ({m['proxy']})" if m["group"] != "main" and m["proxy"] else ""), name]
        + [_fmt(m["metrics"].get(c)) for c in METRIC_KEYS]  # runs older than a metric lack it
        + [f"{m['seconds_per_query'] * 1e3:.2f}", f"{m['train_seconds']:.0f}"]
        for name, m in doc["methods"].items()
    ]
    return _table(
        ["Method", "name"] + [HEADERS[c] for c in METRIC_KEYS] + ["ms / query", "train s"], rows
    )


def per_class_table(doc: dict, key: str) -> list[str]:
    """Returns the per-class table of one metric with the class average (paper appendix)."""
    synsets = sorted({s for m in doc["methods"].values() for s in m["per_class"]})
    names = category_names(synsets)
    first = next(iter(doc["methods"].values()))  # every method sees the same queries
    counts = {s: first["per_class"].get(s, {}).get("count", 0) for s in synsets}
    header = ["Method"] + [f"{names[s]} ({counts[s]})" for s in synsets] + ["class avg"]
    rows = []
    for m in doc["methods"].values():
        label = m["label"] + (f" ({m['proxy']})" if m["group"] != "main" and m["proxy"] else "")
        rows.append(
            [label] + [_fmt(m["per_class"].get(s, {}).get(key)) for s in synsets]
            + [_fmt(m["class_average"][key])]
        )
    return _table(header, rows)


def speed_lines(doc: dict) -> list[str]:
    """Returns the speed comparison sentence, or nothing when it was not measured."""
    s = doc.get("speed")
    if not s:
        return []
    ratio = "n/a" if s["ratio"] is None else (f"{s['ratio']:.0f}x" if s["ratio"] >= 10 else f"{s['ratio']:.2f}x")
    return [
        f"Speed (same run, {doc.get('threads', '?')} CPU threads): `{s['learned_method']}` "
        f"{s['learned_seconds_per_query'] * 1e3:.2f} ms per query (embed + score against "
        f"{doc['num_cads']} CADs) vs proxy brute force {s['proxy_seconds_per_query'] * 1e3:.1f} ms "
        f"per query: proxy / learned = {ratio}."
    ]


def markdown(doc: dict) -> str:
    """Returns the markdown report of one run."""
    title = f"## Evaluation: {doc['protocol']} classes, {doc['boxes']} boxes"
    lines = [
        title, "",
        f"{doc['num_queries']} test queries, {doc['num_cads']} CADs. Command:", "",
        f"```\n{doc.get('command', '')}\n```", "",
        "Main table (paper layout; * = uses scan-CAD or category supervision):", "",
        *main_table(doc), "",
    ]
    if any(m["group"] == "ablation" for m in doc["methods"].values()):
        lines += ["Ablations (weakly supervised; short training runs):", "", *ablation_table(doc), ""]
    if any(m["group"] == "proxy" for m in doc["methods"].values()):
        lines += ["Proxy similarity used directly for retrieval:", "", *proxy_table(doc), ""]
    lines += ["All metrics:", "", *all_metrics_table(doc), ""]
    lines += ["Per-class Top-1 (query count in brackets):", "", *per_class_table(doc, "top1"), ""]
    lines += ["Per-class IoU1:", "", *per_class_table(doc, "iou1"), ""]
    lines += speed_lines(doc)
    return "\n".join(lines) + "\n"


def side_by_side(seen: dict | None, unseen: dict | None, group: str = "main") -> str:
    """Returns the paper's two-protocol table (seen | unseen columns) of runs with one box kind."""
    labels: dict[str, str] = {}
    for doc in (seen, unseen):
        for name, m in (doc or {}).get("methods", {}).items():
            if m["group"] == group or (group == "ablation" and name == "ours"):
                label = m["label"] if group == "main" else f"{m['label']} ({m['proxy']})"
                if group == "ablation" and name == "ours":
                    label = "Ours (checkpoint): listwise on proxy-neighbour batches (combined, its record.json's weights)"
                labels.setdefault(name, label)
    header = ["Method"] + [f"seen {HEADERS[c]}" for c in SEEN_COLUMNS] + [f"unseen {HEADERS[c]}" for c in UNSEEN_COLUMNS]
    rows = []
    for name, label in labels.items():
        row = [label]
        for doc, cols in ((seen, SEEN_COLUMNS), (unseen, UNSEEN_COLUMNS)):
            m = (doc or {}).get("methods", {}).get(name)
            row += [_fmt(m["metrics"][c]) if m else "-" for c in cols]
        rows.append(row)
    return "\n".join(_table(header, rows)) + "\n"


def precise_table(docs: list[dict]) -> str:
    """Returns Top1 / Top5 / Cat of every method of every run, three decimals, one column per run."""
    runs = [(f"{d['protocol']} {'GT' if d['boxes'] == 'gt' else d['boxes']}", d) for d in docs]
    names: dict[str, str] = {}
    for _, d in runs:
        for name, m in d["methods"].items():
            names.setdefault(name, m["label"])
    rows = []
    for name, label in names.items():
        cells = []
        for _, d in runs:
            m = d["methods"].get(name)
            cells.append("-" if m is None else " / ".join(f"{m['metrics'][c]:.3f}" for c in ("top1", "top5", "cat")))
        rows.append([f"{label} (`{name}`)", *cells])
    return "\n".join(_table(["method", *(r for r, _ in runs)], rows)) + "\n"


def _cli(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Lay evaluation JSON runs side by side (seen | unseen).")
    parser.add_argument("runs", nargs="+", type=Path, help="JSON files written by `cadret evaluate`")
    parser.add_argument("--group", default="main", choices=("main", "ablation", "proxy"))
    parser.add_argument("--precise", action="store_true",
                        help="one table of Top1 / Top5 / Cat, three decimals, a column per run")
    args = parser.parse_args(argv)
    docs = [json.loads(p.read_text()) for p in args.runs]
    if args.precise:
        sys.stdout.write(precise_table(docs))
        return 0
    for boxes in ("gt", "predicted"):
        seen = next((d for d in docs if d["protocol"] == "seen" and d["boxes"] == boxes), None)
        unseen = next((d for d in docs if d["protocol"] == "unseen" and d["boxes"] == boxes), None)
        if seen or unseen:
            sys.stdout.write(f"\n{boxes} boxes:\n\n" + side_by_side(seen, unseen, args.group))
    return 0


if __name__ == "__main__":
    sys.exit(_cli())
