"""POST /retrieve's HTTP entry (service/routes/retrieve.py): the body documented in OpenAPI,
JSON 500s counted under the route, JSON body parsing (other body forms: test_bodies.py)."""

from __future__ import annotations

import pytest


def test_openapi_documents_the_request_body(client):
    doc = client.get("/openapi.json").json()
    body = doc["paths"]["/retrieve"]["post"]["requestBody"]
    assert body["required"] is True
    assert body["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/RetrieveRequest"}
    schemas = doc["components"]["schemas"]
    assert {"objects", "top_k", "categories", "exclude"} <= set(schemas["RetrieveRequest"]["properties"])

    def refs(node):
        if isinstance(node, dict):
            for key, value in node.items():
                if key == "$ref":
                    yield value
                else:
                    yield from refs(value)
        elif isinstance(node, list):
            for value in node:
                yield from refs(value)

    found = set(refs(doc))
    assert "#/components/schemas/VoxelObject" in found and "#/components/schemas/PointsObject" in found
    for ref in found:  # every reference of the document resolves
        assert ref.removeprefix("#/components/schemas/") in schemas, ref


def test_internal_failure_is_a_json_500_counted_under_the_route(client, cad_db, db_ids, helpers):
    async def broken(*args, **kwargs):
        raise RuntimeError("encoder exploded")

    client.app.state.batcher.embed = broken
    vox = helpers.cad_voxels(cad_db, db_ids[0])
    r = client.post("/retrieve", json={"objects": [helpers.packed_object(vox.occupancy, vox.scale)]})
    assert r.status_code == 500
    assert r.json()["error"]["code"] == "internal_error" and "exploded" not in r.text  # no internals leak
    text = client.get("/metrics").text
    assert 'cadret_http_requests_total{method="POST",route="/retrieve",status="500"} 1.0' in text


@pytest.mark.parametrize(
    "body, message",
    [
        (b"", "body: not valid JSON at character 0"),
        (b'{"objects": [}', "body: not valid JSON at character 13"),
        (b'\xff\xfe{"objects": []}', "body: not valid JSON (not UTF-8 text)"),
    ],
)
def test_bodies_that_are_not_json(client, body, message):
    r = client.post("/retrieve", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422
    error = r.json()["error"]
    assert error["code"] == "malformed_json" and error["field"] == "body"
    assert error["message"].startswith(message)


def test_a_body_without_content_type_is_read_as_json_and_text_is_415(client, cad_db, db_ids, helpers):
    import json

    vox = helpers.cad_voxels(cad_db, db_ids[1])
    body = json.dumps({"objects": [helpers.packed_object(vox.occupancy, vox.scale)]})
    r = client.post("/retrieve", content=body)
    assert r.status_code == 200 and r.json()["results"][0]["matches"][0]["cad_id"] == db_ids[1]
    r = client.post("/retrieve", content=body, headers={"content-type": "text/plain"})
    assert r.status_code == 415 and r.json()["error"]["field"] == "content-type"  # tests/service/test_bodies.py


def test_nan_literal_is_a_field_error_not_a_json_error(client, cad_db, db_ids, helpers):
    """Python's json reads NaN: pydantic's parser does not; either way the answer names the field."""
    vox = helpers.cad_voxels(cad_db, db_ids[1])
    obj = helpers.packed_object(vox.occupancy, vox.scale)
    import json

    body = json.dumps({"objects": [dict(obj, scale=[float("nan"), 1.0, 1.0])]})
    assert "NaN" in body
    r = client.post("/retrieve", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert r.json()["error"]["field"] == "objects[0].scale"
