"""The FastAPI app factory: ``create_app(settings) -> FastAPI``.

Startup (the lifespan) pins the torch and FAISS thread counts, starts the micro-batcher and
loads or builds the index in a background thread: ``/health/live`` answers at once,
``/health/ready`` only once an index is live (the first start of the embedded default
generates and embeds 3,049 CADs; a warm start loads the persisted index).
"""

from __future__ import annotations

import asyncio
import gc
import logging
import os
import threading
import time
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from service.batcher import MicroBatcher, embed_batch
from service.body_limit import BodyLimitMiddleware
from service.body_parser import BodyParser
from service.deadlines import DeadlineMiddleware
from service.defaults import resolve_cad_root, resolve_checkpoint
from service.errors import drop_fastapi_validation_error, register_error_handlers
from service.metrics import MetricsMiddleware, ServiceMetrics
from service.rebuild import RebuildManager
from service.request_id import HEADER as REQUEST_ID_HEADER
from service.request_id import RequestIdMiddleware
from service.routes import ROUTERS
from service.routes import index as index_routes
from service.routes import retrieve as retrieve_routes
from service.routes.index import SNAPSHOTS_PATH
from service.routes.retrieve import parse_body
from service.routes.web import mount_web
from service.serving_index import build_serving_index, load_serving_version
from service.session import IndexFollower, claim_current, session_owns_current, startup_lock
from service.settings import LOG_FORMAT, Settings
from service.state import IndexHolder
from service.threads import configure_threads, thread_pinner

log = logging.getLogger("cadret.service")

API_DESCRIPTION = """CAD retrieval for scanned objects.

`POST /retrieve` embeds each object (a 32^3 voxel grid with its scale, or points with an
oriented box) under each heading of its box, takes the most similar CADs of the index by
cosine and re-ranks them by grid overlap: id, category, **score in [0, 1] (higher is
better)**, cosine `similarity`, `geometry`, the `heading_turns` it matched at, rank, a 4x4
transform placing the normalised CAD into the (turned) box, and a per-object `confidence`.
See docs/API.md.
"""


class StartupState:
    """What the startup thread is doing (for /health/ready and the logs)."""

    def __init__(self) -> None:
        self.stage = "starting"
        self.done = 0
        self.total = 0
        self.error: str | None = None
        self.cad_root: Path | None = None
        self.checkpoint: Path | None = None
        self.seconds: float | None = None
        self.built: bool | None = None
        # the served version against the CAD folder's content: "checked" (before ready),
        # "checking" (in the background after ready), "current", "changed: ...", "check failed: ..."
        self.catalog = "checked"
        self.finished = threading.Event()

    def progress(self, stage: str, done: int, total: int) -> None:
        self.stage, self.done, self.total = stage, done, total

    def describe(self) -> str:
        if self.error:
            return f"startup failed: {self.error}"
        if self.total:
            return f"startup: {self.stage} {self.done}/{self.total}"
        return f"startup: {self.stage}"


def clean_store(settings: Settings, jobs: RebuildManager) -> list[str]:
    """Removes what killed processes left in the index store (``IndexStore.clean``); versions
    that never became current only while no rebuild job runs, holding the jobs' lock so that
    none starts meanwhile (a sibling's job may be between its save and moving CURRENT)."""
    from index.store import IndexStore

    lock = jobs.files.try_lock()
    try:
        removed = IndexStore(settings.index_dir).clean(orphans=lock is not None)
    finally:
        if lock is not None:
            lock.close()
    if removed:
        log.info("index store: removed %d leftovers of killed writers: %s", len(removed), ", ".join(removed))
    return removed


def _release_freed_memory() -> None:
    """Hands the heap freed by the catalog walk back to the kernel: it ran after startup's
    objects were frozen, and each server process would otherwise keep it."""
    gc.collect()
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: the memory stays reusable by this process
        pass


def _check_catalog(app: FastAPI, serving) -> None:
    """Compares the version served since startup with the CAD folder as it is now; when the
    folder changed, a rebuild job builds the new version and swaps it in as an admin rebuild does
    (the stored version answers meanwhile). Runs after ready, so a warm start does not wait for a
    walk of the whole catalog."""
    from index.build import catalog_changes

    settings: Settings = app.state.settings
    state: StartupState = app.state.startup
    t0 = time.perf_counter()
    try:
        change = catalog_changes(serving.manifest, state.cad_root, settings.cache_dir, settings.index_type)
        _release_freed_memory()
    except Exception as exc:  # the served version stays; the check's failure is reported
        state.catalog = f"check failed: {type(exc).__name__}: {exc}"
        log.error("catalog check of %s failed: %s; serving index %s as loaded", state.cad_root, exc,
                  serving.version)
        return
    if change is None:
        state.catalog = "current"
        log.info("catalog check: index %s is current for %s (%.2f s)", serving.version, state.cad_root,
                 time.perf_counter() - t0)
        return
    live = app.state.holder.current
    if live is not None and live.version != serving.version:  # replaced meanwhile (a rebuild, a follow)
        state.catalog = "current"
        return
    try:
        job = app.state.jobs.start(state.cad_root, state.checkpoint, settings.index_type)
    except Exception as exc:  # e.g. another process's job runs: its result is followed
        state.catalog = f"changed: {change}; no rebuild started here ({exc})"
        log.warning("catalog check: %s since index %s; %s", change, serving.version, exc)
        return
    state.catalog = f"changed: {change}; rebuild job {job.id}"
    log.warning("catalog check: %s since index %s was built: rebuild job %s builds the new one "
                "(the loaded index answers meanwhile)", change, serving.version, job.id)
    app.state.jobs.join()
    state.catalog = "current" if job.status == "succeeded" else f"changed: {change}; rebuild job {job.id} {job.status}: {job.error}"


def _startup(app: FastAPI) -> None:
    """Resolves the CAD folder and checkpoint, loads or builds the index, makes it live.

    Under the cache's startup lock, so the processes of a session (service/session.py) never
    generate or build the same files twice: the first builds, the others load its result; a
    process joining a session that already set up the store adopts the store's CURRENT."""
    settings: Settings = app.state.settings
    state: StartupState = app.state.startup
    start = time.perf_counter()
    try:
        configure_threads(settings)

        def waiting() -> None:
            state.stage = "waiting for another process's startup build"

        with startup_lock(settings, on_wait=waiting):
            clean_store(settings, app.state.jobs)
            adopted = session_owns_current(settings)
            serving = None
            if adopted is not None:
                state.stage = "loading the session's index"
                try:
                    serving = load_serving_version(settings, adopted)
                    state.checkpoint, state.cad_root, state.built = serving.checkpoint_path, serving.cad_root, False
                except Exception as exc:  # e.g. damaged on disk: start as configured instead
                    log.warning("could not adopt the session's index %s (%s): starting from the "
                                "configured folder and checkpoint", adopted, exc)
            if serving is None:
                state.stage = "checkpoint"
                state.checkpoint = resolve_checkpoint(settings)
                state.stage = "database"
                state.cad_root = resolve_cad_root(settings)
                built = build_serving_index(
                    settings, state.cad_root, state.checkpoint, settings.index_type, state.progress,
                    trust_stored=settings.catalog_check == "background",
                )
                serving = built.serving
                state.built = built.built
                if not built.catalog_checked:
                    state.catalog = "checking"
                claim_current(settings)
        if app.state.freeze_gc:
            # what start-up made (modules, torch, the index) stays for the process's life: out
            # of the collector's reach, full collections stop the event loop far less
            # (docs/benchmarks/service.md)
            gc.collect()
            gc.freeze()
        state.seconds = time.perf_counter() - start
        state.stage = "ready"
        app.state.holder.swap(serving)
        # finished at the swap: an index seen live (/health/ready, /metrics) also takes admin calls
        state.finished.set()
        app.state.metrics.set_index(serving.version, serving.index.size, serving.index.index_type, serving.trained)
        log.info(
            "ready in %.2f s: index %s, %d CADs, %s, checkpoint %s (%s)",
            state.seconds,
            serving.version,
            serving.index.size,
            "built" if state.built else "loaded from disk",
            state.checkpoint,
            "trained" if serving.trained else "UNTRAINED: freshly initialised weights",
        )
        if state.catalog == "checking":
            threading.Thread(target=_check_catalog, args=(app, serving), name="catalog-check", daemon=True).start()
    except Exception as exc:  # ready stays false and says why
        state.error = f"{type(exc).__name__}: {exc}"
        log.exception("startup failed")
        state.finished.set()  # a success set it at the swap, once: never again after the index is live


class ServiceApp(FastAPI):
    """The FastAPI app with the service's own outer ASGI layers: the request id (outermost, so
    every answer carries it), metrics (they see every response, 408s and 413s included), the
    body deadline and the body limit (snapshot uploads have their own), in front of FastAPI's
    own stack."""

    def build_middleware_stack(self):
        settings = self.state.settings
        stack = BodyLimitMiddleware(super().build_middleware_stack(), max_bytes=settings.max_body_bytes,
                                    per_path={SNAPSHOTS_PATH: (settings.max_snapshot_bytes,
                                                               "CADRET_MAX_SNAPSHOT_BYTES")})
        stack = DeadlineMiddleware(stack, seconds=settings.body_timeout_s)
        return RequestIdMiddleware(MetricsMiddleware(stack, metrics=self.state.metrics, routes=self.router.routes))

    def openapi(self) -> dict:
        if self.openapi_schema is None:
            schema = super().openapi()  # sets self.openapi_schema
            schema.setdefault("components", {}).setdefault("schemas", {}).update(
                {**retrieve_routes.request_schemas(), **index_routes.request_schemas()})
            drop_fastapi_validation_error(schema)
        return self.openapi_schema


def _telemetry_option(settings: Settings) -> dict:
    """Returns FastAPI's ``telemetry`` argument: its native OpenTelemetry instrumentation off
    unless ``CADRET_OTEL`` (on, FastAPI keeps its own defaults)."""
    if settings.otel:
        return {}
    return {"telemetry": {"tracing": False, "metrics": False, "logs": False}}


def create_app(settings: Settings | None = None, *, freeze_gc: bool | None = None) -> ServiceApp:
    """Returns the service app for ``settings`` (default: read from the environment).

    ``freeze_gc`` (default: True when the settings come from the environment, as in the
    processes of `cadret serve`) moves everything start-up allocated out of the garbage
    collector's reach (``gc.freeze``) once the index is live. Apps built with explicit
    settings (tests, embedding) leave the collector alone, so they can be freed."""
    if freeze_gc is None:
        freeze_gc = settings is None
    settings = settings or Settings()
    metrics = ServiceMetrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        configure_threads(settings)
        if not logging.getLogger().handlers:  # a process of `cadret serve --processes N`
            logging.basicConfig(level=settings.log_level.upper(), format=LOG_FORMAT)
        log.info(
            "pid %d: %d encoder workers x %d torch threads, faiss %d",
            os.getpid(), settings.workers_per_process, settings.torch_threads, settings.faiss_threads,
        )
        batcher = MicroBatcher(
            embed_batch,
            max_batch=settings.max_batch,
            max_wait_ms=settings.max_wait_ms,
            on_batch=lambda n, s: (metrics.batch_size.observe(n), metrics.batch_seconds.observe(s)),
            on_timing=metrics.observe_encoder,
            thread_init=lambda: configure_threads(settings),
            workers=settings.workers_per_process,
            pin_threads=thread_pinner(settings),
        )
        await batcher.start()
        app.state.batcher = batcher
        follower = None
        if settings.serve_session:  # one of several processes: follow the store's CURRENT
            follower = IndexFollower(settings, app.state.holder, metrics, app.state.jobs.swap_lock)
            follower.start()
        app.state.follower = follower
        task = asyncio.get_running_loop().run_in_executor(None, _startup, app)
        try:
            yield
        finally:
            if follower is not None:
                follower.stop()
            await batcher.stop()
            app.state.body_parser.close()
            metrics.close()
            if not task.done():
                log.info("shutting down while the startup build runs; it finishes in the background")

    app = ServiceApp(
        title="cadret",
        version="0.1.0",
        description=API_DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # served by service.routes.web from local assets, not a CDN
        redoc_url=None,  # ReDoc would load its script from a CDN: a blank page offline
        **_telemetry_option(settings),
    )
    app.state.settings = settings
    app.state.metrics = metrics
    app.state.holder = IndexHolder()
    app.state.startup = StartupState()
    app.state.freeze_gc = bool(freeze_gc)
    app.state.draining = False  # set by the server on SIGTERM (service/supervisor.py)
    app.state.jobs = RebuildManager(settings, app.state.holder, metrics)
    app.state.body_parser = BodyParser(parse_body)
    metrics.watch_jobs(app.state.jobs.files.states)
    if settings.cors_origins:  # opt-in: without it browsers keep other origins' pages out
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "HEAD", "POST", "DELETE"],
            allow_headers=["Authorization", "Content-Type", REQUEST_ID_HEADER.decode()],
            expose_headers=[REQUEST_ID_HEADER.decode(), "Location"],
            max_age=600,
        )
    register_error_handlers(app)
    for router in ROUTERS:
        app.include_router(router)
    mount_web(app)
    return app


def wait_ready(app: FastAPI, timeout: float = 600.0) -> None:
    """Blocks until the startup thread finished; RuntimeError when it failed or timed out."""
    state: StartupState = app.state.startup
    if not state.finished.wait(timeout):
        raise RuntimeError(f"service not ready after {timeout} s ({state.describe()})")
    if state.error:
        raise RuntimeError(state.describe())
