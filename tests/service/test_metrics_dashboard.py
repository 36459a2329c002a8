"""/metrics as operators expect it (real HTTP): the standard process, platform and GC
collectors, queue wait vs encoder compute, documentation routes under their own names, the
admin job states; and every metric the Grafana dashboard in docs/ names is served."""

from __future__ import annotations

import json
import re
from pathlib import Path

import httpx

DASHBOARD = Path(__file__).resolve().parents[2] / "docs" / "grafana-dashboard.json"
_PROMQL_WORDS = {"by", "without", "on", "ignoring", "group_left", "group_right", "bool", "and", "or",
                 "unless", "offset", "le", "inf", "nan"}


def dashboard_metrics() -> set[str]:
    """Returns the metric names in the dashboard's PromQL expressions."""
    names = set()
    for panel in json.loads(DASHBOARD.read_text())["panels"]:
        for target in panel["targets"]:
            expr = re.sub(r'"[^"]*"', "", target["expr"])  # label values
            expr = re.sub(r"\{[^}]*\}", "", expr)  # label matchers
            expr = re.sub(r"\[[^\]]*\]", "", expr)  # ranges
            expr = re.sub(r"\b(by|without|on|ignoring)\s*\([^)]*\)", "", expr)  # grouping labels
            for m in re.finditer(r"[A-Za-z_:][A-Za-z0-9_:]*(?![A-Za-z0-9_:])(?!\s*\()", expr):
                word = m.group(0)
                if word.lower() not in _PROMQL_WORDS and not re.fullmatch(r"[0-9.e+-]+", word):
                    names.add(word)
    return names


def exposed(text: str) -> set[str]:
    """Returns every sample name in an exposition, and the sample names of every declared
    family (a labelled counter shows no sample before its first increment)."""
    names = {ln.split("{")[0].split(" ")[0] for ln in text.splitlines() if ln and not ln.startswith("#")}
    for ln in text.splitlines():
        if ln.startswith("# TYPE "):
            _, _, name, kind = ln.split(" ", 3)
            base = name.removesuffix("_total")
            names |= {name, base + "_total"} if kind == "counter" else {name}
            if kind == "histogram":
                names |= {name + "_bucket", name + "_sum", name + "_count"}
    return names


def _sample(text: str, name: str, **labels) -> float:
    want = ",".join(f'{k}="{v}"' for k, v in labels.items())
    for ln in text.splitlines():
        if ln.startswith(name + ("{" + want + "}" if want else " ")) or (want and ln.startswith(name + "{") and all(
                f'{k}="{v}"' in ln for k, v in labels.items())):
            return float(ln.rsplit(" ", 1)[1])
    raise AssertionError(f"no sample {name} {labels}")


def test_metrics_operators_expect_and_the_dashboard(make_live_server, cad_db, db_ids, helpers):
    base = make_live_server()
    vox = helpers.cad_voxels(cad_db, db_ids[2])
    body = {"objects": [helpers.packed_object(vox.occupancy, vox.scale)] * 3, "top_k": 3}
    with httpx.Client(base_url=base, timeout=30) as http:
        for _ in range(4):
            assert http.post("/retrieve", json=body).status_code == 200
        assert http.get("/docs").status_code == 200
        assert http.get("/openapi.json").status_code == 200
        assert http.get("/nowhere").status_code == 404
        text = http.get("/metrics").text
    # the standard collectors, on the service's own registry
    assert _sample(text, "process_resident_memory_bytes") > 10e6
    assert _sample(text, "process_cpu_seconds_total") > 0
    assert _sample(text, "process_open_fds") > 0
    assert 'python_info{' in text and "python_gc_collections_total" in text
    # queue wait per request, compute per encoder call: 4 requests; their calls took time
    assert _sample(text, "cadret_encoder_queue_wait_seconds_count") == 4
    calls = _sample(text, "cadret_encoder_compute_seconds_count")
    assert 1 <= calls <= 4 and _sample(text, "cadret_encoder_compute_seconds_sum") > 0
    assert calls == _sample(text, "cadret_encoder_batch_duration_seconds_count")
    # documentation routes under their own names, an unknown path as unmatched
    assert _sample(text, "cadret_http_requests_total", route="/docs", status="200") == 1
    assert _sample(text, "cadret_http_requests_total", route="/openapi.json", status="200") == 1
    assert _sample(text, "cadret_http_requests_total", route="unmatched", status="404") == 1
    for state in ("queued", "running", "succeeded", "failed"):
        assert _sample(text, "cadret_admin_jobs", state=state) == 0

    named = dashboard_metrics()
    assert len(named) >= 15 and "cadret_encoder_queue_wait_seconds_bucket" in named
    missing = sorted(named - exposed(text))
    assert not missing, f"the dashboard names metrics /metrics does not serve: {missing}"


def test_dashboard_parser_finds_a_missing_metric():
    assert "cadret_nothing_total" not in exposed("# TYPE cadret_http_requests counter\n")
    assert dashboard_metrics() - exposed("") == dashboard_metrics()
