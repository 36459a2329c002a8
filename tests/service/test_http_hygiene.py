"""HTTP conventions over real HTTP (uvicorn): HEAD on the health endpoints, Allow on every 405,
X-Request-ID accepted or generated and echoed, opt-in CORS."""

from __future__ import annotations

import re

import httpx


def test_head_allow_and_request_id(make_live_server):
    base = make_live_server(admin_token="t")
    with httpx.Client(base_url=base, timeout=30) as http:
        for path in ("/health/live", "/health/ready"):
            head = http.head(path)
            assert head.status_code == 200 and head.content == b"", path
            assert head.headers["content-type"] == "application/json"
        for method, path, allow in [("PUT", "/retrieve", "POST"), ("DELETE", "/health/live", "GET, HEAD"),
                                    ("GET", "/index/versions/x/pin", "DELETE, POST"),
                                    ("PATCH", "/index/versions/x", "GET"), ("GET", "/index/rollback", "POST")]:
            r = http.request(method, path)
            assert r.status_code == 405, (method, path)
            assert r.headers["allow"] == allow, (method, path)
            err = r.json()["error"]
            assert err["code"] == "method_not_allowed" and err["field"] == "method"
            assert method in err["message"] and allow in err["message"]

        given = http.get("/health/live", headers={"X-Request-ID": "trace-7f3a:span-01"})
        assert given.headers["x-request-id"] == "trace-7f3a:span-01"
        made = {http.get("/health/live").headers["x-request-id"] for _ in range(3)}
        assert len(made) == 3 and all(re.fullmatch(r"[0-9a-f]{32}", m) for m in made)
        # a header that could forge log lines is replaced, not echoed
        for hostile in ("a b", "x" * 200, "id;rm"):
            got = http.get("/health/live", headers={"X-Request-ID": hostile}).headers["x-request-id"]
            assert re.fullmatch(r"[0-9a-f]{32}", got), hostile
        # errors answered before the app (413 of the body limit) and 4xx carry it too
        big = http.post("/retrieve", content=b"x" * (33 * 1024 * 1024), headers={"X-Request-ID": "big-1"})
        assert big.status_code == 413 and big.headers["x-request-id"] == "big-1"
        bad = http.post("/retrieve", json={"objects": []}, headers={"X-Request-ID": "bad-1"})
        assert bad.status_code == 422 and bad.headers["x-request-id"] == "bad-1"


def test_cors_only_when_configured(make_live_server):
    origin = "http://viewer.example:5173"
    preflight = {"Origin": origin, "Access-Control-Request-Method": "POST",
                 "Access-Control-Request-Headers": "content-type, x-request-id"}
    closed = make_live_server()
    with httpx.Client(base_url=closed, timeout=30) as http:
        r = http.get("/health/live", headers={"Origin": origin})
        assert "access-control-allow-origin" not in r.headers
        assert "access-control-allow-origin" not in http.options("/retrieve", headers=preflight).headers
    opened = make_live_server(cors_origins=[origin])
    with httpx.Client(base_url=opened, timeout=30) as http:
        pre = http.options("/retrieve", headers=preflight)
        assert pre.status_code == 200
        assert pre.headers["access-control-allow-origin"] == origin
        assert "POST" in pre.headers["access-control-allow-methods"]
        assert "x-request-id" in pre.headers["access-control-allow-headers"].lower()
        r = http.get("/health/ready", headers={"Origin": origin})
        assert r.headers["access-control-allow-origin"] == origin
        assert "x-request-id" in r.headers["access-control-expose-headers"].lower()
        other = http.get("/health/ready", headers={"Origin": "http://elsewhere.example"})
        assert "access-control-allow-origin" not in other.headers
        denied = http.options("/retrieve", headers={**preflight, "Origin": "http://elsewhere.example"})
        assert denied.status_code == 400
