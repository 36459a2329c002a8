"""parse_request's fast path (ValidRequestFastPath) accepts exactly what RetrieveRequest
accepts, with the same result, and leaves every error to RetrieveRequest."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from pydantic import ValidationError

from service.errors import InvalidRequestError
from service.routes.retrieve import parse_request
from service.schemas import PointsObject, RetrieveRequest, ValidRequestFastPath, VoxelObject

_rng = np.random.default_rng(3)
_GRID = _rng.random((32, 32, 32)) < 0.1
_PTS = (_rng.random((50, 3)) - 0.5).round(4)
_BOX = {"center": [1.0, 0.5, 2.0], "extents": [0.4, 0.8, 0.6], "rotation": {"yaw": 0.3, "up": "z"}}
_PACKED = {"voxels": {"packed": base64.b64encode(np.packbits(_GRID)).decode()}, "scale": [0.5, 0.7, 0.5]}

VALID = {
    "packed": {"objects": [_PACKED], "top_k": 3},
    "packed with box": {"objects": [dict(_PACKED, box=_BOX)]},
    "sparse": {"objects": [{"voxels": {"indices": np.argwhere(_GRID).tolist()}, "resolution": 32,
                            "scale": [1, 2, 3]}]},
    "dense": {"objects": [{"voxels": {"dense": _GRID.astype(int).tolist()}, "scale": [1, 1, 1]}]},
    "points list": {"objects": [{"points": _PTS.tolist(), "box": _BOX}]},
    "points base64": {"objects": [{"points": {"base64": base64.b64encode(_PTS.astype("<f4").tobytes()).decode()},
                                   "box": dict(_BOX, rotation={"quaternion": [1, 0, 0, 0]})}]},
    "matrix rotation, filters": {"objects": [{"points": _PTS.tolist(), "box": dict(
        _BOX, rotation={"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]})}, _PACKED],
        "categories": ["chair", "04379243"], "exclude": ["03001627/abc"], "top_k": 7},
    "integer points": {"objects": [{"points": [[1, 2, 3], [4, 5, 6]], "box": _BOX}]},
}

INVALID = {
    "both kinds": {"objects": [dict(_PACKED, points=_PTS.tolist(), box=_BOX)]},
    "neither kind": {"objects": [{"scale": [1, 1, 1]}]},
    "two voxel encodings": {"objects": [{"voxels": {"packed": "AA==", "dense": []}, "scale": [1, 1, 1]}]},
    "points a string": {"objects": [{"points": "1 2 3", "box": _BOX}]},
    "points of two numbers": {"objects": [{"points": [[1, 2]], "box": _BOX}]},
    "points base64 and extra key": {"objects": [{"points": {"base64": "AAAA", "dtype": "f4"}, "box": _BOX}]},
    "points without box": {"objects": [{"points": _PTS.tolist()}]},
    "object a list": {"objects": [[1, 2, 3]]},
    "no objects": {"objects": []},
    "unknown top-level key": {"objects": [_PACKED], "topk": 3},
}


@pytest.mark.parametrize("name", sorted(VALID))
def test_fast_path_parses_valid_bodies_like_the_tagged_model(name):
    raw = json.dumps(VALID[name]).encode()
    fast, tagged = ValidRequestFastPath.model_validate_json(raw), RetrieveRequest.model_validate_json(raw)
    assert fast.model_dump() == tagged.model_dump()
    parsed = parse_request(raw)
    assert isinstance(parsed, RetrieveRequest)
    for obj in parsed.objects:  # the service tells the kinds apart by these classes
        assert isinstance(obj, VoxelObject) != isinstance(obj, PointsObject)
        assert isinstance(obj, VoxelObject) == ("voxels" in obj.model_fields_set)


@pytest.mark.parametrize("name", sorted(INVALID))
def test_fast_path_rejects_what_the_tagged_model_rejects_and_errors_are_the_tagged_ones(name):
    raw = json.dumps(INVALID[name]).encode()
    with pytest.raises(ValidationError):
        ValidRequestFastPath.model_validate_json(raw)
    with pytest.raises(ValidationError) as tagged:
        RetrieveRequest.model_validate_json(raw)
    with pytest.raises(InvalidRequestError) as got:
        parse_request(raw)
    # the API's error is RetrieveRequest's: same first location and message
    first = tagged.value.errors(include_url=False)[0]
    assert got.value.details[0]["message"] == first["msg"]
    assert len(got.value.details) == min(20, tagged.value.error_count())
