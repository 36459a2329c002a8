"""The OpenAPI document tells the truth (service/schemas.py examples, service/errors.py
``error_responses``).

- Every schema carries examples, each valid for its model, and the request examples are
  requests the real service answers.
- The error statuses of every operation are derived from what the service really answers:
  every operation of /openapi.json is driven with bad requests (unknown path ids, missing and
  wrong tokens, admin disabled, bodies that are not JSON, not a request, too large, of another
  media type, an app with no index), and the set of error statuses answered must equal the set
  declared (500 is declared everywhere; it is provoked where a fault can be injected).
"""

from __future__ import annotations

import json

import pytest
from pydantic import BaseModel

TOKEN = "openapi-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
MAX_BODY = 64 * 1024
# service/deadlines.py answers these in front of routing, on any operation whose body stalls (408) or that the
# shutdown grace cuts (503 shutting_down): connection-level, not per route (docs/API.md), tested in test_reliability.py
MIDDLEWARE_STATUSES = {408}


def _models() -> dict[str, type[BaseModel]]:
    import service.schemas as schemas

    return {name: obj for name, obj in vars(schemas).items()
            if isinstance(obj, type) and issubclass(obj, BaseModel) and obj.__module__ == schemas.__name__}


def _component(schema: dict) -> str | None:
    """Returns the component a body schema refers to (``$ref``, or one member of ``anyOf``)."""
    refs = [schema.get("$ref")] + [s.get("$ref") for s in schema.get("anyOf", [])]
    names = [r.rsplit("/", 1)[-1] for r in refs if r]
    return names[0] if names else None


def _operations(doc: dict):
    for path, operations in doc["paths"].items():
        for method, operation in operations.items():
            yield path, method, operation


@pytest.fixture
def admin_client(make_client, cad_db_b):
    return make_client(admin_token=TOKEN, allowed_roots=[cad_db_b.parent], max_body_bytes=MAX_BODY)


@pytest.fixture
def doc(admin_client) -> dict:
    return admin_client.get("/openapi.json").json()


def test_every_schema_carries_examples_valid_for_its_model(doc):
    schemas = doc["components"]["schemas"]
    assert "HTTPValidationError" not in schemas and "ValidationError" not in schemas
    models = _models()
    for name, schema in schemas.items():
        assert schema.get("examples"), f"schema {name} has no example"
        assert name in models, f"schema {name} is no model of service/schemas.py"
        for example in schema["examples"]:
            models[name].model_validate(example)  # raises on an example its model refuses
    # bodies that are no component (files, metrics text) carry their example inline
    for path, method, operation in _operations(doc):
        contents = [r.get("content", {}) for r in operation["responses"].values()]
        contents.append(operation.get("requestBody", {}).get("content", {}))
        for content in contents:
            for media, entry in content.items():
                has_example = _component(entry.get("schema", {})) or "example" in entry or "examples" in entry
                assert has_example, f"{method.upper()} {path} {media} has no example"


def test_request_examples_are_requests_the_service_answers(admin_client, doc):
    from service.schemas import RetrieveResponse

    schemas = doc["components"]["schemas"]
    ex = {name: schema["examples"] for name, schema in schemas.items()}
    points = ex["PointsObject"][0]["points"]
    bodies = list(ex["RetrieveRequest"])
    bodies += [{"objects": [obj]} for kind in ("VoxelObject", "PointsObject", "MeshObject") for obj in ex[kind]]
    bodies += [{"objects": [{"points": _points_in(kind, box), "box": box}]}
               for kind in ("Box", "Scan2CADBox", "WorldAxisBox") for box in ex[kind]]
    bodies += [{"objects": [{"points": points, "box": {"center": [0.2, 0.2, 0.4], "extents": [0.5, 0.85, 0.45],
                                                       "rotation": rot}}]}
               for kind in ("QuaternionRotation", "MatrixRotation", "YawRotation") for rot in ex[kind]]
    bodies += [{"objects": [{"voxels": v, "scale": [0.55, 0.65, 0.52]}]} for kind in ("SparseVoxels", "PackedVoxels")
               for v in ex[kind]]
    bodies += [{"objects": [{"points": p, "box": ex["WorldAxisBox"][0]}]} for p in ex["Base64Points"]]
    bodies += [{"objects": [{"mesh": m, "box": ex["WorldAxisBox"][0]}]} for m in ex["MeshBody"]]
    for body in bodies:
        r = admin_client.post("/retrieve", json=body)
        assert r.status_code == 200, (body, r.text)
        answer = RetrieveResponse.model_validate(r.json())
        assert len(answer.results) == len(body["objects"]) and answer.results[0].matches
    # the dense example is shortened to 2^3: the service says the grid must be 32^3
    r = admin_client.post("/retrieve", json={"objects": [{"voxels": ex["DenseVoxels"][0], "scale": [1, 1, 1]}]})
    assert r.status_code == 422 and "32" in r.json()["error"]["message"]
    rebuild = admin_client.post("/index/rebuild", json=ex["RebuildRequest"][0], headers=AUTH)
    assert rebuild.status_code == 403 and rebuild.json()["error"]["field"] == "cad_root"  # not an allowed root


def _points_in(kind: str, box: dict) -> list[list[float]]:
    """Returns 27 world points well inside a box example (through the service's own box reading)."""
    import numpy as np

    import service.schemas as schemas
    from service.query import to_box

    oriented = to_box(getattr(schemas, kind).model_validate(box), "box")
    grid = np.stack(np.meshgrid(*[[-0.3, 0.0, 0.3]] * 3, indexing="ij"), -1).reshape(-1, 3)
    return oriented.box_to_world(grid * oriented.extents).tolist()


def _declared(operation: dict) -> set[int]:
    return {int(status) for status in operation["responses"] if int(status) >= 400}


class Answers:
    """The error statuses each operation answered, every body checked against ErrorResponse."""

    def __init__(self) -> None:
        self.seen: dict[tuple[str, str], set[int]] = {}

    def record(self, key: tuple[str, str], response) -> None:
        from service.schemas import ErrorResponse

        if response.status_code >= 400:
            body = ErrorResponse.model_validate(response.json())  # the one error shape, nothing else
            assert body.error.status == response.status_code, response.text
            self.seen.setdefault(key, set()).add(response.status_code)
        else:
            self.seen.setdefault(key, set())


def _probe(client, path: str, method: str, operation: dict, answers: Answers, example: dict | None) -> None:
    """Sends one operation the generic bad requests: unknown ids, bad tokens, bad bodies."""
    key = (path, method)
    unknown = path
    for param in operation.get("parameters", []):
        if param["in"] == "path":
            unknown = unknown.replace("{" + param["name"] + "}", f"no-such-{param['name']}")
    body = json.dumps(example).encode() if example is not None else None
    typed = {"content-type": "application/json"} if body is not None else {}
    for headers in ({}, {"Authorization": "Bearer wrong"}, AUTH):
        answers.record(key, client.request(method, unknown, headers={**headers, **typed}, content=body))
    if "requestBody" in operation:
        for bad in (b"{not json", b"[]", b'{"no_such_field": 1}', b'{"objects": "x"}', b"x" * (MAX_BODY + 1)):
            answers.record(key, client.request(method, unknown, headers={**AUTH, "content-type": "application/json"},
                                               content=bad))
        for media in ("text/plain", "application/octet-stream"):  # the example body, labelled otherwise
            answers.record(key, client.request(method, unknown, headers={**AUTH, "content-type": media},
                                               content=body or b"\x00\x01"))


def test_every_error_status_answered_is_declared(make_client, admin_client, doc, cad_db, cad_db_b, db_ids,
                                                 helpers, tmp_path):
    """Derives what each operation can answer from real requests; compares with the document."""
    examples = {name: schema["examples"][0] for name, schema in doc["components"]["schemas"].items()}

    def example_of(operation):
        name = _component(operation.get("requestBody", {}).get("content", {}).get("application/json", {})
                          .get("schema", {}))
        return examples.get(name) if name else None

    answers = Answers()
    # no admin token: admin endpoints are off (the body limits still answer first)
    disabled = make_client(max_body_bytes=MAX_BODY, max_snapshot_bytes=MAX_BODY)
    # its startup fails (no checkpoint): no index, and no folders a rebuild could start from
    not_ready = make_client(checkpoint=tmp_path / "no-checkpoint", ready=False, admin_token=TOKEN)
    not_ready.app.state.startup.finished.wait(60)
    for path, method, operation in _operations(doc):
        for client in (admin_client, disabled, not_ready):
            _probe(client, path, method, operation, answers, example_of(operation))

    # what the generic probes cannot reach: the real ids, a running job, bad folders, a fault
    cad_id = db_ids[0]
    answers.record(("/cads/{synset}/{model_id}", "get"), admin_client.get(f"/cads/{cad_id}"))
    answers.record(("/cads/{synset}/{model_id}/mesh", "get"), admin_client.get(f"/cads/{cad_id}/mesh"))
    rebuild = ("/index/rebuild", "post")
    for body in ({"cad_root": "/etc"}, {"cad_root": str(cad_db_b.parent / "missing")}, {"index_type": "annoy"}):
        answers.record(rebuild, admin_client.post("/index/rebuild", json=body, headers=AUTH))
    answers.record(rebuild, not_ready.post("/index/rebuild", json={}, headers=AUTH))  # nothing resolved
    # a stored version whose files changed: its export is refused, and an upload of that name
    # with the original files conflicts with it
    from index.store import IndexStore

    live = admin_client.get("/index").json()["version"]
    archive = admin_client.get(f"/index/versions/{live}/snapshot", headers=AUTH)
    assert archive.status_code == 200, archive.text
    stored = IndexStore(admin_client.app.state.settings.index_dir).versions_dir / live / "manifest.json"
    original = stored.read_bytes()
    manifest = json.loads(original)
    name = sorted(manifest["files"])[0]
    manifest["files"][name] = "0" * 64 if isinstance(manifest["files"][name], str) else {
        **manifest["files"][name], "sha256": "0" * 64}
    stored.write_text(json.dumps(manifest))
    answers.record(("/index/versions/{version}/snapshot", "get"),
                   admin_client.get(f"/index/versions/{live}/snapshot", headers=AUTH))
    up = admin_client.post(
        "/index/snapshots", content=archive.content, headers={**AUTH, "content-type": "application/x-tar"})
    answers.record(("/index/snapshots", "post"), up)
    stored.write_bytes(original)
    startup = admin_client.app.state.startup.finished
    startup.clear()  # as while the service is still starting
    answers.record(("/index/rollback", "post"), admin_client.post("/index/rollback", json={"version": live},
                                                                  headers=AUTH))
    startup.set()
    started = admin_client.post("/index/rebuild", json={"cad_root": str(cad_db_b)}, headers=AUTH)
    assert started.status_code == 202, started.text
    answers.record(rebuild, admin_client.post("/index/rebuild", json={}, headers=AUTH))  # one job at a time
    answers.record(("/index/rollback", "post"), admin_client.post("/index/rollback", json={"version": live},
                                                                  headers=AUTH))
    job = ("/index/jobs/{job_id}", "get")
    answers.record(job, admin_client.get(f"/index/jobs/{started.json()['id']}", headers=AUTH))
    vox = helpers.cad_voxels(cad_db, cad_id)
    good = {"objects": [helpers.packed_object(vox.occupancy, vox.scale)]}
    answers.record(("/retrieve", "post"), admin_client.post("/retrieve", json={**good, "top_k": 10**6}))
    for route in ("/retrieve", "/retrieve/scene"):  # a body that is no gzip stream
        answers.record((route, "post"), admin_client.post(
            route, content=b"not gzip", headers={"content-type": "application/json", "content-encoding": "gzip"}))
    answers.record(("/cads/{synset}/{model_id}/mesh", "get"), admin_client.get(f"/cads/{cad_id}/mesh?format=stl"))

    async def broken(*args, **kwargs):
        raise RuntimeError("injected fault")

    disabled.app.state.batcher.embed = broken
    answers.record(("/retrieve", "post"), disabled.post("/retrieve", json=good))

    problems = []
    for path, method, operation in _operations(doc):
        answered = answers.seen.get((path, method), set()) - MIDDLEWARE_STATUSES
        declared = _declared(operation)
        assert not declared & MIDDLEWARE_STATUSES, f"{method.upper()} {path} declares a middleware status"
        if answered - declared:
            problems.append(f"{method.upper()} {path} answers {sorted(answered - declared)}, undeclared")
        if declared - answered - {500}:
            problems.append(f"{method.upper()} {path} declares {sorted(declared - answered - {500})}, never answered")
        assert 500 in declared, f"{method.upper()} {path} does not declare its 500"
        for status in declared:
            schema = operation["responses"][str(status)]["content"]["application/json"]["schema"]
            assert schema == {"$ref": "#/components/schemas/ErrorResponse"}, (path, method, status)
    assert not problems, "\n".join(problems)
    assert 500 in answers.seen[("/retrieve", "post")]  # the injected fault: declared, answered in the shape
    _wait_job(admin_client, started.json()["id"])


def _wait_job(client, job_id: str, timeout: float = 120.0) -> None:
    """Lets the rebuild finish before the app stops (its thread writes into the test's cache)."""
    import time

    deadline = time.time() + timeout
    while time.time() < deadline:
        if client.get(f"/index/jobs/{job_id}", headers=AUTH).json()["status"] in ("succeeded", "failed"):
            return
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not finish")
