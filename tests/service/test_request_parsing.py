"""parse_request on large bodies: the cyclic collector paused for the parse, and restored."""

from __future__ import annotations

import gc
import json

import numpy as np
import pytest

from service.errors import InvalidRequestError, MalformedJsonError
from service.routes import retrieve
from service.routes.retrieve import PAUSE_GC_FROM_BYTES, parse_request

_BOX = {"center": [0.0, 0.0, 0.0], "extents": [1.0, 1.0, 1.0], "rotation": {"yaw": 0.2, "up": "z"}}


def _points_body(n: int, **extra) -> bytes:
    pts = (np.random.default_rng(5).random((n, 3)) - 0.5).round(5).tolist()
    return json.dumps({"objects": [{"points": pts, "box": _BOX, **extra}]}).encode()


@pytest.fixture
def collections():
    """Counts the collector's runs while the test body runs."""
    runs = [0]

    def count(phase, info):
        runs[0] += phase == "start"

    gc.callbacks.append(count)
    yield runs
    gc.callbacks.remove(count)


def test_a_large_body_is_parsed_without_collections_and_the_collector_comes_back(collections, monkeypatch):
    raw = _points_body(60_000)  # ~1.8 MB, ~4 objects a point: hundreds of collections otherwise
    assert len(raw) >= PAUSE_GC_FROM_BYTES and gc.isenabled()
    collections[0] = 0
    paused = parse_request(raw)
    # none during the parse; the first allocation after it may start one (the pile-up of the pause)
    assert collections[0] <= 1 and gc.isenabled()
    monkeypatch.setattr(retrieve, "PAUSE_GC_FROM_BYTES", len(raw) + 1)  # the same body, collector running
    running = parse_request(raw)
    assert collections[0] > 10  # so the count above could have failed
    assert paused.model_dump() == running.model_dump()
    assert len(paused.objects[0].points) == 60_000


@pytest.mark.parametrize(
    "broken, error",
    [(lambda raw: raw, InvalidRequestError), (lambda raw: raw[:-1], MalformedJsonError)],
    ids=["unknown key", "not JSON"],
)
def test_a_rejected_large_body_restores_the_collector(broken, error):
    raw = broken(_points_body(40_000, colour="red"))
    assert len(raw) >= PAUSE_GC_FROM_BYTES
    with pytest.raises(error):
        parse_request(raw)
    assert gc.isenabled()


def test_a_collector_disabled_by_the_caller_stays_disabled():
    raw = _points_body(40_000)
    gc.disable()
    try:
        parse_request(raw)
        assert not gc.isenabled()
    finally:
        gc.enable()
