"""The browser pages: the demo page (``/`` and ``/demo``) and the Swagger UI (``/docs``), with
their JavaScript served by the app itself, so both work on a host without internet access.

The libraries come from npm at build time (``service/web/package.json``, ``make web`` runs
``npm ci``) and are served out of ``service/web/node_modules``; the page's own files are
``service/web/static/`` and its sample scene ``service/web/sample/`` (``service.demo_sample``).
"""

from __future__ import annotations

import logging
from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles

log = logging.getLogger("cadret.service")
router = APIRouter(include_in_schema=False)

WEB_DIR = Path(__file__).resolve().parents[1] / "web"
MODULES = WEB_DIR / "node_modules"
# URL prefix -> folder: the page's files, its sample scene, the npm packages it and /docs use
STATIC = {
    "/demo/static": WEB_DIR / "static",
    "/demo/sample": WEB_DIR / "sample",
    "/vendor/three": MODULES / "three",
    "/vendor/swagger-ui": MODULES / "swagger-ui-dist",
}


def web_assets_missing() -> list[str]:
    """Returns the asset folders that are not there (the npm packages before ``make web``)."""
    return [str(path) for path in STATIC.values() if not path.is_dir()]


@router.get("/")
@router.get("/demo")
async def demo_page() -> FileResponse:
    return FileResponse(WEB_DIR / "static" / "index.html", media_type="text/html")


@router.get("/docs")
async def swagger_ui() -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url="/openapi.json",
        title="cadret API",
        swagger_js_url="/vendor/swagger-ui/swagger-ui-bundle.js",
        swagger_css_url="/vendor/swagger-ui/swagger-ui.css",
        swagger_favicon_url="/vendor/swagger-ui/favicon-32x32.png",
    )


def mount_web(app: FastAPI) -> None:
    """Serves the asset folders under their prefixes (a missing one is logged and left out, so
    its URLs answer 404 in the JSON error shape)."""
    for prefix, folder in STATIC.items():
        if folder.is_dir():
            app.mount(prefix, StaticFiles(directory=folder), name=prefix.strip("/").replace("/", "-"))
    if missing := web_assets_missing():
        log.warning("web assets not built (%s): run `make web` for /demo and /docs", ", ".join(missing))
