"""The demo page (/demo) and the Swagger UI (/docs) in a real headless chromium against a real
server: the page loads the bundled sample, retrieves, shows what /retrieve answers and draws the
placed CADs; then a PLY file with a box entered by hand; nothing is fetched from another host.
Saves docs/demo/demo.png.

Skips without chromium (Debian: apt-get install chromium), the websockets package, or the npm
libraries (make web)."""

from __future__ import annotations

import base64
import itertools
import json
import math
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

import httpx
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SCREENSHOT = REPO / "docs" / "demo" / "demo.png"


def _browser() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if path := shutil.which(name):
            return path
    pytest.skip("no chromium on PATH (Debian: apt-get install chromium)")


class DevTools:
    """One page of a headless chromium, driven over the DevTools protocol (a websocket)."""

    def __init__(self, executable: str, profile: str) -> None:
        from websockets.sync.client import connect

        self.proc = subprocess.Popen(
            [executable, "--headless", "--no-sandbox", "--no-first-run", "--disable-extensions",
             "--use-angle=swiftshader", "--enable-unsafe-swiftshader",  # WebGL without a GPU
             "--remote-debugging-port=0", f"--user-data-dir={profile}", "--window-size=1400,1200",
             "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        active = Path(profile) / "DevToolsActivePort"
        deadline = time.time() + 30
        while not (active.is_file() and len(active.read_text().split()) >= 2):
            if time.time() > deadline or self.proc.poll() is not None:
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.05)
        port = active.read_text().split()[0]
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list") as r:
            page = next(t for t in json.load(r) if t["type"] == "page")
        self.ws = connect(page["webSocketDebuggerUrl"], max_size=None)
        self.ids = itertools.count(1)
        self.requests: list[str] = []
        self.exceptions: list[str] = []
        for domain in ("Page", "Runtime", "Network"):
            self.call(f"{domain}.enable")

    def call(self, method: str, **params):
        i = next(self.ids)
        self.ws.send(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == i:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]
            if msg.get("method") == "Network.requestWillBeSent":
                self.requests.append(msg["params"]["request"]["url"])
            elif msg.get("method") == "Runtime.exceptionThrown":
                self.exceptions.append(json.dumps(msg["params"]["exceptionDetails"])[:500])

    def js(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, awaitPromise=True, returnByValue=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait(self, expression: str, timeout: float = 60.0):
        deadline = time.time() + timeout
        while time.time() < deadline:
            if value := self.js(f"(() => {{ try {{ return {expression}; }} catch (e) {{ return null; }} }})()"):
                return value
            time.sleep(0.1)
        status = self.js("document.body ? document.body.dataset.state + ': ' + "
                         "(document.getElementById('status') || {}).textContent : 'no body'")
        raise AssertionError(f"timed out waiting for {expression} (page {status}; {self.exceptions})")

    def screenshot(self) -> bytes:
        height = self.js("document.documentElement.scrollHeight")
        self.call("Emulation.setDeviceMetricsOverride", width=1400, height=int(height),
                  deviceScaleFactor=1, mobile=False)
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        self.ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


@pytest.fixture
def browser():
    executable = _browser()
    pytest.importorskip("websockets", reason="the websockets package drives chromium (pip install websockets)")
    from service.routes.web import web_assets_missing

    if missing := web_assets_missing():
        pytest.skip(f"web assets not built (make web): {missing}")
    profile = tempfile.mkdtemp(prefix="cadret-chromium-")
    tools = DevTools(executable, profile)
    yield tools
    tools.close()
    shutil.rmtree(profile, ignore_errors=True)


def _sample_body(top_k: int) -> dict:
    """The body the page sends for the sample, built here from its files (the reference)."""
    from readers.ply import read_ply

    sample = REPO / "service" / "web" / "sample"
    points = read_ply(sample / "scene.ply").points.astype("<f4")
    models = json.loads((sample / "full_annotations.json").read_text())[0]["aligned_models"]
    b64 = base64.b64encode(points.tobytes()).decode()
    return {"objects": [{"points": {"base64": b64}, "box": {k: m[k] for k in ("trs", "bbox", "center")}}
                        for m in models], "top_k": top_k}


# a picture counts as drawn when it holds more than a handful of distinct colours
DISTINCT_COLOURS = """((el) => {
  const c = document.createElement('canvas'); c.width = 64; c.height = 64;
  const g = c.getContext('2d'); g.drawImage(el, 0, 0, 64, 64);
  const d = g.getImageData(0, 0, 64, 64).data; const seen = new Set();
  for (let i = 0; i < d.length; i += 4) seen.add((d[i] << 16) | (d[i + 1] << 8) | d[i + 2]);
  return seen.size; })"""


@pytest.mark.slow
def test_the_demo_page_retrieves_the_sample_in_a_real_browser(browser, make_live_server, tmp_path):
    from cadret.atomic import SHARED, write_bytes_atomic

    base = make_live_server(checkpoint=REPO / "checkpoints" / "default", cache_dir=tmp_path / "cache")
    browser.call("Page.navigate", url=f"{base}/demo")
    browser.wait("document.body.dataset.state === 'ready'")
    browser.js("document.getElementById('load-sample').click()")
    browser.wait("document.body.dataset.state === 'scan'")
    reference = httpx.post(f"{base}/retrieve", json=_sample_body(top_k=5), timeout=120).json()
    n = len(reference["results"])
    assert browser.js("document.querySelectorAll('#boxes tbody tr').length") == n == 5

    browser.js("document.getElementById('retrieve').click()")
    browser.wait("['done', 'error'].includes(document.body.dataset.state)", timeout=240)
    assert browser.js("document.body.dataset.state") == "done", browser.js("document.getElementById('status').textContent")

    shown = browser.js("""[...document.querySelectorAll('#results .object')].map((o) => ({
        confidence: o.querySelector('.confidence').textContent,
        ids: [...o.querySelectorAll('.match')].map((m) => m.dataset.cadId),
        scores: [...o.querySelectorAll('.match .score')].map((s) => s.textContent)}))""")
    assert len(shown) == n
    for got, want in zip(shown, reference["results"], strict=True):
        assert got["ids"] == [m["cad_id"] for m in want["matches"]]
        assert got["scores"] == [f"{m['score']:.3f}" for m in want["matches"]]
        assert got["confidence"] == f"{want['confidence']:.2f}"
    # every match has its picture, drawn from its GLB
    pictures = browser.js(f"[...document.querySelectorAll('#results img')].map((i) => i.dataset.rendered ? {DISTINCT_COLOURS}(i) : 0)")
    assert len(pictures) == sum(len(r["matches"]) for r in reference["results"])
    assert min(pictures) > 8, pictures
    # the 3D view: each object's top CAD placed from the scene GLB, the canvas drawn
    assert browser.js("Number(document.getElementById('view').dataset.placed)") == n
    assert browser.js(f"{DISTINCT_COLOURS}(document.querySelector('#view canvas'))") > 20
    # offline: every request of the page went to the service itself
    assert browser.requests and all(u.startswith(base) or u.startswith("data:") for u in browser.requests), \
        [u for u in browser.requests if not u.startswith(base)]
    assert not browser.exceptions
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(SCREENSHOT, browser.screenshot(), permissions=SHARED)

    # a PLY file of one's own and a box entered in world axes (here: the sample's, as a user
    # would read it off the scene: centre, sizes along x, y, z, heading in degrees)
    center, size, heading = _world_axis(_sample_body(1)["objects"][2]["box"])
    doc = browser.call("DOM.getDocument")["root"]["nodeId"]
    node = browser.call("DOM.querySelector", nodeId=doc, selector="#ply-file")["nodeId"]
    browser.call("DOM.setFileInputFiles", nodeId=node, files=[str(REPO / "service/web/sample/scene.ply")])
    browser.wait("document.body.dataset.state === 'scan'")
    assert browser.js("document.querySelectorAll('#boxes tbody tr').length") == 0
    for field, value in (("bx-center", center), ("bx-size", size), ("bx-heading", [heading])):
        browser.js(f"document.getElementById('{field}').value = {json.dumps(', '.join(map(repr, value)))}")
    browser.js("document.getElementById('add-box').click()")
    browser.js("document.getElementById('top-k').value = 3")
    browser.js("document.getElementById('retrieve').click()")
    browser.wait("document.body.dataset.state === 'done' && document.querySelectorAll('.object').length === 1",
                 timeout=240)
    body = _sample_body(3)
    body["objects"] = [{"points": body["objects"][0]["points"],
                        "box": {"center": center, "size": size, "heading": math.radians(heading), "up": "z"}}]
    want = httpx.post(f"{base}/retrieve", json=body, timeout=120).json()["results"][0]
    got = browser.js("[...document.querySelectorAll('.match')].map((m) => m.dataset.cadId)")
    assert got == [m["cad_id"] for m in want["matches"]]
    assert browser.js("document.querySelector('.confidence').textContent") == f"{want['confidence']:.2f}"


def _world_axis(scan2cad: dict) -> tuple[list[float], list[float], float]:
    """A z-up Scan2CAD box as (centre, world sizes [dx, dy, dz], heading in degrees), worked out
    from its trs: box +Y is world +Z, the heading the angle of box +X in the xy plane."""
    from geometry import OrientedBox

    box = OrientedBox.from_scan2cad(scan2cad["trs"], scan2cad["bbox"], scan2cad["center"])
    rot, ext = box.rotation, box.extents
    assert np.allclose(rot[:, 1], [0, 0, 1], atol=1e-9)  # upright in a z-up scan
    heading = math.degrees(math.atan2(rot[1, 0], rot[0, 0]))
    return box.center.tolist(), [float(ext[0]), float(ext[2]), float(ext[1])], heading


@pytest.mark.slow
def test_swagger_ui_loads_from_the_service_itself(browser, make_live_server):
    base = make_live_server()
    browser.call("Page.navigate", url=f"{base}/docs")
    title = browser.wait("document.querySelector('.swagger-ui .info .title').textContent", timeout=60)
    assert title.startswith("cadret")
    assert browser.wait("document.querySelectorAll('.opblock').length", timeout=30) >= 8
    paths = browser.js("[...document.querySelectorAll('.opblock-summary-path')].map((e) => e.textContent)")
    assert "/retrieve/scene" in "".join(paths)
    assert all(u.startswith(base) or u.startswith("data:") for u in browser.requests), browser.requests


def test_pages_and_assets_are_served(client):
    for path in ("/", "/demo"):
        r = client.get(path)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert '"three": "/vendor/three/build/three.module.js"' in r.text
    r = client.get("/docs")
    assert r.status_code == 200 and "/vendor/swagger-ui/swagger-ui-bundle.js" in r.text
    assert "cdn." not in r.text
    assert client.get("/redoc").status_code == 404
    assert client.get("/demo/sample/full_annotations.json").json()[0]["aligned_models"]
    r = client.get("/demo/static/nothing.js")
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
    from service.routes.web import web_assets_missing

    if not web_assets_missing():
        r = client.get("/vendor/three/build/three.module.js")
        assert r.status_code == 200 and "javascript" in r.headers["content-type"]
        assert client.get("/vendor/swagger-ui/swagger-ui.css").status_code == 200


def test_the_sample_scene_is_what_its_generator_writes(tmp_path):
    """The shipped sample is what `python -m service.demo_sample` writes (byte for byte here;
    to float noise where another numpy or scikit-image rounds the simulation differently)."""
    pytest.importorskip("skimage", reason="the scan simulator's TSDF meshing needs scikit-image")
    from readers.ply import read_ply
    from service.demo_sample import write_demo_sample

    summary = write_demo_sample(tmp_path)
    shipped = REPO / "service" / "web" / "sample"
    assert summary["points"] > 5000 and len(summary["objects"]) == 5
    fresh, kept = read_ply(tmp_path / "scene.ply"), read_ply(shipped / "scene.ply")
    assert fresh.points.shape == kept.points.shape
    assert np.allclose(fresh.points, kept.points, atol=1e-4) and np.array_equal(fresh.colors, kept.colors)

    def boxes(folder):
        models = json.loads((folder / "full_annotations.json").read_text())[0]["aligned_models"]
        return [(m["catid_cad"], np.concatenate([m["trs"][k] for k in ("translation", "rotation", "scale")]))
                for m in models]

    for (cat_a, a), (cat_b, b) in zip(boxes(tmp_path), boxes(shipped), strict=True):
        assert cat_a == cat_b and np.allclose(a, b, atol=1e-6)
    assert os.path.getsize(shipped / "scene.ply") < 300_000  # small enough to ship
