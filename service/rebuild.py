"""Admin rebuild jobs: build a new index in the background, validate it, swap it in atomically.

One job at a time (a second request gets 409). The job builds from the caches (a new CAD
folder re-voxelises only new meshes; a new checkpoint re-embeds, a known one does not),
validates the result (count; every probed CAD retrieves itself first through the new
encoder), persists it as a new version, swaps the live snapshot and only then moves the
store's ``CURRENT``. Queries in flight keep the snapshot they hold; a failure at any step
leaves the old index live and the job reports the error.
"""

from __future__ import annotations

import datetime as _dt
import hmac
import logging
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path

from service.errors import (
    AdminDisabledError,
    ForbiddenPathError,
    InvalidInputError,
    JobRunningError,
    NotFoundError,
    UnauthorizedError,
)
from service.settings import Settings
from service.state import IndexHolder

log = logging.getLogger("cadret.service")


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def check_admin(settings: Settings, authorization: str | None) -> None:
    """Raises unless ``authorization`` is ``Bearer <CADRET_ADMIN_TOKEN>`` (constant-time compare)."""
    if settings.admin_token is None or not settings.admin_token.get_secret_value():
        raise AdminDisabledError("admin endpoints are disabled: CADRET_ADMIN_TOKEN is not set")
    scheme, _, given = (authorization or "").partition(" ")
    expected = settings.admin_token.get_secret_value().encode("utf-8")
    ok = hmac.compare_digest(given.strip().encode("utf-8"), expected)
    if scheme.lower() != "bearer" or not ok:
        raise UnauthorizedError("missing or wrong bearer token", "Authorization")


def allowed_path(settings: Settings, raw: str, field: str, also: tuple[Path, ...] = ()) -> Path:
    """Returns ``raw`` resolved when it lies under an allowed root; ForbiddenPathError otherwise."""
    path = Path(raw).expanduser().resolve()
    roots = [Path(r).expanduser().resolve() for r in settings.allowed_roots] + [
        p.resolve() for p in also
    ]
    if not any(path == r or path.is_relative_to(r) for r in roots):
        raise ForbiddenPathError(
            f"{field} {raw!r} is not under CADRET_ALLOWED_ROOTS "
            f"({', '.join(map(str, settings.allowed_roots)) or 'none configured'})",
            field,
        )
    if not path.is_dir():
        raise InvalidInputError(f"{field} {raw!r} is not a folder", field)
    return path


@dataclass
class Job:
    id: str
    cad_root: Path
    checkpoint: Path
    index_type: str
    status: str = "queued"
    stage: str = "queued"
    done: int = 0
    total: int = 0
    error: str | None = None
    version: str | None = None
    created: str = ""
    finished: str | None = None

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "status": self.status,
            "stage": self.stage,
            "done": self.done,
            "total": self.total,
            "error": self.error,
            "version": self.version,
            "created": self.created,
            "finished": self.finished,
        }


class RebuildManager:
    """Runs at most one rebuild job at a time in a background thread."""

    def __init__(self, settings: Settings, holder: IndexHolder, metrics) -> None:
        self.settings = settings
        self.holder = holder
        self.metrics = metrics
        self._lock = threading.Lock()
        self._jobs: dict[str, Job] = {}
        self._running: str | None = None
        self._thread: threading.Thread | None = None

    def get(self, job_id: str) -> Job:
        job = self._jobs.get(job_id)
        if job is None:
            raise NotFoundError(f"no rebuild job {job_id!r}", "job_id")
        return job

    def start(self, cad_root: Path, checkpoint: Path, index_type: str) -> Job:
        """Starts a job; JobRunningError (409) while another one runs."""
        with self._lock:
            if self._running is not None:
                raise JobRunningError(f"rebuild job {self._running} is still running")
            job = Job(uuid.uuid4().hex, cad_root, checkpoint, index_type, created=_now())
            self._jobs[job.id] = job
            self._running = job.id
        self._thread = threading.Thread(target=self._run, args=(job,), name=f"rebuild-{job.id[:8]}", daemon=True)
        self._thread.start()
        return job

    def join(self, timeout: float | None = None) -> None:
        """Waits for the running job's thread (tests, shutdown)."""
        if self._thread is not None:
            self._thread.join(timeout)

    def _progress(self, job: Job):
        def report(stage: str, done: int, total: int) -> None:
            job.stage, job.done, job.total = stage, done, total

        return report

    def _run(self, job: Job) -> None:
        from service.app import configure_threads

        job.status = "running"
        try:
            configure_threads(self.settings)
            new = build_serving_index(
                self.settings, job.cad_root, job.checkpoint, job.index_type, self._progress(job), swap_current=False
            )
            old = self.holder.swap(new.serving)
            new.make_current()
            job.version = new.serving.version
            self.metrics.set_index(new.serving.version, new.serving.index.size, new.serving.index.index_type, new.serving.trained)
            self.metrics.index_swaps.inc()
            log.info(
                "rebuild %s: swapped index %s -> %s (%d CADs)",
                job.id,
                old.version if old else None,
                new.serving.version,
                new.serving.index.size,
            )
            job.status = "succeeded"
            job.stage = "done"
        except Exception as exc:  # a failed job keeps the old index and says why
            log.error("rebuild %s failed: %s", job.id, exc)
            job.status = "failed"
            job.error = f"{type(exc).__name__}: {exc}"
        finally:
            job.finished = _now()
            self.metrics.rebuilds.labels(job.status).inc()
            with self._lock:
                self._running = None


@dataclass
class BuiltServing:
    serving: object  # ServingIndex
    store: object  # IndexStore
    built: bool

    def make_current(self) -> None:
        """Points the store's CURRENT at this version (after the in-memory swap)."""
        if self.store.current_version() != self.serving.version:
            self.store.set_current(self.serving.version)


def build_serving_index(
    settings: Settings,
    cad_root: Path,
    checkpoint: Path,
    index_type: str,
    progress=None,
    *,
    swap_current: bool = True,
) -> BuiltServing:
    """Returns a validated ServingIndex for (cad_root, checkpoint): loaded or built + persisted.

    With ``swap_current=False`` a newly built version is persisted but `CURRENT` is left for
    the caller to move (``BuiltServing.make_current``) once the in-memory swap is done.
    """
    from index.build import load_or_build
    from index.store import IndexStore
    from model.checkpoint import load_checkpoint
    from model.encoder import FrozenEncoder
    from service.state import ServingIndex

    loaded = load_checkpoint(checkpoint)
    loaded.encoder.eval()
    stored, result = load_or_build(
        cad_root,
        loaded,
        settings.cache_dir,
        store_dir=settings.index_dir,
        index_type=index_type,
        embed_batch=settings.embed_batch,
        validate_probes=settings.validate_probes,
        progress=progress,
        make_current=swap_current,
    )
    store = IndexStore(settings.index_dir)
    built = result is not None
    # queries run through the frozen graph: no GIL round trip per operator (model/encoder.py)
    encoder = FrozenEncoder(loaded.encoder)
    serving = ServingIndex(
        index=stored.index,
        manifest=stored.manifest,
        encoder=encoder,
        checkpoint_path=Path(checkpoint),
        checkpoint_record=dict(loaded.record or {}),
        cad_root=Path(cad_root),
    )
    return BuiltServing(serving=serving, store=store, built=built)
