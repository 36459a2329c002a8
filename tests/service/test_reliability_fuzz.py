"""No input gives a 5xx (issue #21 F2): generated requests against a real server.

- schemathesis draws requests for every operation of the OpenAPI document, fitting and not
  fitting the schemas;
- a hypothesis fuzzer puts extreme numbers (huge, tiny, subnormal, negative zero, beyond
  int64) into well-formed /retrieve bodies of every object and box form.

Every answer must be below 500, and a 4xx must be in the service's error shape. The size is
``CADRET_FUZZ_EXAMPLES`` cases per operation and mode (schemathesis, default 25) and
``CADRET_FUZZ_NUMBERS`` bodies (default 10x that): a few hundred requests each in CI;
``make fuzz`` runs thousands. Each test
prints its request count (``pytest -s``). Both are seeded (hypothesis ``derandomize``).
"""

from __future__ import annotations

import math
import os

import httpx
import pytest

schemathesis = pytest.importorskip("schemathesis", reason="the `fuzz` extra: pip install -e '.[fuzz]'")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

EXAMPLES = int(os.environ.get("CADRET_FUZZ_EXAMPLES", "25"))
NUMBERS = int(os.environ.get("CADRET_FUZZ_NUMBERS", str(EXAMPLES * 10)))
TOKEN = "fuzz-token"
SETTINGS = dict(deadline=None, derandomize=True, database=None, print_blob=True,
                suppress_health_check=list(HealthCheck))


def _check(response, what) -> None:
    assert response.status_code < 500, f"{what}: {response.status_code} {response.text[:500]}"
    if response.status_code >= 400:
        error = response.json()["error"]
        assert error["status"] == response.status_code and error["code"] and error["message"], what


def _probe_operation(operation, mode, base: str, session, sent: dict) -> None:
    """Sends ``EXAMPLES`` generated requests of one operation in one generation mode."""
    from hypothesis.errors import Unsatisfiable

    label = f"{operation.label} ({mode.value})"

    @settings(max_examples=EXAMPLES, **SETTINGS)
    @given(case=operation.as_strategy(generation_mode=mode))
    def probe(case):
        response = case.call(base_url=base, session=session, timeout=60,
                             headers={"Authorization": f"Bearer {TOKEN}"})
        sent["requests"] += 1
        sent["4xx"] += 400 <= response.status_code < 500
        _check(response, f"{label}: {case.path_parameters} {case.query} {case.body!r}"[:800])

    try:
        probe()
    except Unsatisfiable:  # nothing breaks the schema of an operation without parameters
        assert mode.value == "negative", label


def test_schemathesis_finds_no_server_error(make_live_server, capsys):
    import requests
    from schemathesis import GenerationMode

    schemathesis.serializer.alias("application/x-tar", "application/octet-stream")  # snapshot uploads: raw bytes
    base = make_live_server(as_served=True, admin_token=TOKEN)
    schema = schemathesis.openapi.from_url(base + "/openapi.json")
    sent = {"requests": 0, "4xx": 0}
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 8  # every route of the service is in the document
    with requests.Session() as session:
        for operation in operations:
            for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
                _probe_operation(operation, mode, base, session, sent)
    with capsys.disabled():
        print(f"\nschemathesis: {sent['requests']} requests over {len(operations)} operations, "
              f"{sent['4xx']} 4xx, 0 5xx")
    assert sent["requests"] >= len(operations) * 2


# ---------------------------------------------------------------- extreme numbers
EXTREME_FLOATS = st.one_of(
    st.sampled_from([0.0, -0.0, 1e-320, -1e-320, 5e-324, 1e-300, 1e-45, 1e-7, -1.0, 1e7, 1e38, 3.5e38,
                     1e200, 1e300, 1.7976931348623157e308, -1.7976931348623157e308]),
    st.floats(allow_nan=False, allow_infinity=False),
)
EXTREME_INTS = st.one_of(
    st.sampled_from([-1, 31, 32, 2**31, -(2**31) - 1, 2**63 - 1, 2**63, -(2**63) - 1, 10**31, -(10**31)]),
    st.integers(),
)


FLOAT = st.floats(-0.5, 0.5)
SIZE = st.floats(0.5, 2.0)
VEC3 = st.lists(FLOAT, min_size=3, max_size=3)
SIZES = st.lists(SIZE, min_size=3, max_size=3)
QUAT = st.lists(st.floats(0.1, 1.0), min_size=4, max_size=4)
UP = st.sampled_from(["y", "z"])
ROTATION = st.one_of(
    st.fixed_dictionaries({"quaternion": QUAT}),
    st.just({"matrix": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}),
    st.fixed_dictionaries({"yaw": st.floats(-7, 7), "up": UP}),
)
BOX = st.one_of(
    st.fixed_dictionaries({"center": VEC3, "extents": SIZES, "rotation": ROTATION}),
    st.fixed_dictionaries({"trs": st.fixed_dictionaries({"translation": VEC3, "rotation": QUAT, "scale": SIZES}),
                           "bbox": SIZES, "center": VEC3}),
    st.fixed_dictionaries({"center": VEC3, "size": SIZES, "heading": FLOAT, "up": UP}),
)
POINTS = st.lists(VEC3, min_size=1, max_size=40)
TRIPLES = st.lists(st.lists(st.integers(0, 31), min_size=3, max_size=3), min_size=1, max_size=12)
OBJECT = st.one_of(
    st.fixed_dictionaries({"voxels": st.fixed_dictionaries({"indices": TRIPLES}), "scale": SIZES},
                          optional={"box": BOX, "resolution": st.just(32)}),
    st.fixed_dictionaries({"points": POINTS, "box": BOX}),
    st.fixed_dictionaries({"mesh": st.fixed_dictionaries({"vertices": POINTS, "faces": TRIPLES}), "box": BOX}),
)
SANE_BODY = st.fixed_dictionaries(
    {"objects": st.lists(OBJECT, min_size=1, max_size=3)},
    optional={"top_k": st.integers(1, 10), "rerank": st.integers(0, 50), "min_score": st.floats(0, 0.5),
              "heading_search": st.sampled_from([1, 2, 4])},
)


def _numbers(value, path=()):
    """Yields the path of every number in a JSON value."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _numbers(item, (*path, key))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _numbers(item, (*path, i))
    elif isinstance(value, int | float) and not isinstance(value, bool):
        yield path


@st.composite
def hostile_bodies(draw):
    """A well-formed body of sane numbers with one to three of them made extreme."""
    body = draw(SANE_BODY)
    paths = list(_numbers(body))
    for path in draw(st.lists(st.sampled_from(paths), min_size=1, max_size=3, unique=True)):
        parent = body
        for key in path[:-1]:
            parent = parent[key]
        parent[path[-1]] = draw(EXTREME_INTS if isinstance(parent[path[-1]], int) else EXTREME_FLOATS)
    return body


def test_extreme_numbers_in_well_formed_bodies_give_no_server_error(make_live_server, capsys):
    import json

    base = make_live_server(as_served=True, min_points=1)  # a few generated points are enough to reach the encoder
    sent = {"requests": 0, "200": 0}
    with httpx.Client(base_url=base, timeout=60) as http:
        @settings(max_examples=NUMBERS, **SETTINGS)
        @given(body=hostile_bodies())
        def probe(body):
            response = http.post("/retrieve", content=json.dumps(body).encode(),
                                 headers={"content-type": "application/json"})
            sent["requests"] += 1
            sent["200"] += response.status_code == 200
            _check(response, json.dumps(body)[:800])
            if response.status_code == 200:  # what is answered is finite
                for result in response.json()["results"]:
                    for match in result["matches"]:
                        assert all(math.isfinite(v) for row in match["transform"] for v in row), body

        probe()
    with capsys.disabled():
        print(f"\nextreme numbers: {sent['requests']} requests, {sent['200']} answered 200, 0 5xx")
    assert sent["requests"] >= NUMBERS // 2
