"""Admin rebuild jobs: build a new index in the background, validate it, swap it in atomically.

One job at a time, across all processes of the service (a second request gets 409). The job
builds through service/serving_index.py from the caches (a new CAD folder re-voxelises only
new meshes; a new checkpoint re-embeds, a known one does not), validates the result (count;
every probed CAD retrieves itself first through the new encoder), persists it as a new
version, swaps the live snapshot and only then moves the store's ``CURRENT``. Queries in
flight keep the snapshot they hold; a failure at any step leaves the old index live and the
job reports the error.

Several processes (``cadret serve`` with ``CADRET_PROCESSES`` > 1) share the job state through
files under ``CACHE_DIR/jobs``: ``<id>.json`` (written atomically as the job moves on, so any
process answers ``GET /index/jobs/{id}``) and ``.lock``, an exclusive ``flock`` held by the
process that runs a job (the 409 of every other process; the kernel releases it when that
process dies, and a job whose file still says running then reads as failed). The other
processes pick the new version up from the store's ``CURRENT`` (service/session.py).
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import re
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from cadret.atomic import write_text_atomic
from cadret.locks import is_locked, try_lock
from service.errors import JobRunningError, NotFoundError
from service.serving_index import build_serving_index
from service.settings import Settings
from service.state import IndexHolder
from service.threads import configure_threads

log = logging.getLogger("cadret.service")


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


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

    def to_file(self) -> dict:
        """Returns what the job's state file holds: the API fields and what the job was given."""
        return {**self.to_json(), "cad_root": str(self.cad_root), "checkpoint": str(self.checkpoint),
                "index_type": self.index_type, "pid": os.getpid()}

    @classmethod
    def from_file(cls, data: dict) -> Job:
        names = cls.__dataclass_fields__
        kwargs = {k: v for k, v in data.items() if k in names}
        kwargs["cad_root"], kwargs["checkpoint"] = Path(data["cad_root"]), Path(data["checkpoint"])
        return cls(**kwargs)


JOB_ID = re.compile(r"[0-9a-f]{32}")


class JobFiles:
    """The rebuild jobs' state shared by the processes of a service (one folder).

    ``<id>.json``: a job's state, rewritten atomically; ``RUNNING``: the id of the running job;
    ``.lock``: exclusively ``flock``-ed by the process running a job. ``flock`` locks belong to
    an open file, so the lock also keeps out a second manager in the same process."""

    keep = 100  # state files kept (newest first)

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def path(self, job_id: str) -> Path:
        return self.root / f"{job_id}.json"

    def try_lock(self):
        """Returns the open lock file, locked; None while another job holds it."""
        return try_lock(self.root / ".lock")

    def locked(self) -> bool:
        """Returns True while some process holds the lock (a job runs)."""
        return is_locked(self.root / ".lock")

    def write(self, job: Job) -> None:
        write_text_atomic(self.path(job.id), json.dumps(job.to_file(), sort_keys=True))

    def read(self, job_id: str) -> dict | None:
        """Returns a job's state, or None when there is no readable state file."""
        try:
            data = json.loads(self.path(job_id).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        needed = ("id", "status", "stage", "done", "total", "created", "cad_root", "checkpoint", "index_type")
        if not isinstance(data, dict) or any(k not in data for k in needed):
            log.warning("rebuild job state file %s is not readable: ignored", self.path(job_id))
            return None
        return data

    def set_running(self, job_id: str | None) -> None:
        if job_id is None:
            (self.root / "RUNNING").unlink(missing_ok=True)
        else:
            write_text_atomic(self.root / "RUNNING", job_id + "\n")

    def running(self) -> str | None:
        try:
            return (self.root / "RUNNING").read_text(encoding="utf-8").strip() or None
        except FileNotFoundError:
            return None

    def states(self) -> dict[str, int]:
        """Returns how many kept jobs are in each status; a job whose file says queued or
        running while no process holds the lock counts as failed (its process died)."""
        counts: dict[str, int] = {}
        busy = None
        for path in self.root.glob("*.json"):
            data = self.read(path.stem)
            status = data.get("status") if data else None
            if status in ("queued", "running"):
                busy = self.locked() if busy is None else busy
                status = status if busy else "failed"
            if status:
                counts[status] = counts.get(status, 0) + 1
        return counts

    def prune(self) -> None:
        files = sorted(self.root.glob("*.json"), key=lambda p: p.stat().st_mtime, reverse=True)
        for old in files[self.keep:]:
            old.unlink(missing_ok=True)


class RebuildManager:
    """Runs at most one rebuild job at a time (in this process and its siblings), in a
    background thread; ``swap_lock`` is held while a job swaps its index and moves `CURRENT`."""

    progress_every = 0.5  # seconds between two writes of a running job's state file

    def __init__(self, settings: Settings, holder: IndexHolder, metrics) -> None:
        self.settings = settings
        self.holder = holder
        self.metrics = metrics
        self.files = JobFiles(settings.jobs_dir)
        self.swap_lock = threading.Lock()
        self._lock = threading.Lock()
        self._jobs: dict[str, Job] = {}
        self._lock_file = None
        self._thread: threading.Thread | None = None

    def get(self, job_id: str) -> Job:
        """Returns a job of any process of the service; NotFoundError for an unknown id."""
        job = self._jobs.get(job_id)
        if job is not None:
            return job
        data = self.files.read(job_id) if JOB_ID.fullmatch(job_id) else None
        if data is None:
            raise NotFoundError(f"no rebuild job {job_id!r}", "job_id")
        if data.get("status") in ("queued", "running") and not self.files.locked():
            # nobody holds the lock: the job finished meanwhile, or its process died
            data = self.files.read(job_id) or data
            if data.get("status") in ("queued", "running"):
                if data.get("version") and data["version"] == self._live_version():
                    # its process died after CURRENT moved to the version it built: it succeeded
                    data.update(status="succeeded", stage="done")
                else:
                    data.update(status="failed", error=f"the process running this job (pid {data.get('pid')}) "
                                "exited before the job finished")
        return Job.from_file(data)

    def _live_version(self) -> str | None:
        from index.store import IndexStore

        try:
            return IndexStore(self.settings.index_dir).current_version()
        except OSError:
            return None

    def start(self, cad_root: Path, checkpoint: Path, index_type: str) -> Job:
        """Starts a job; JobRunningError (409) while another one runs in any process."""
        with self._lock:
            lock_file = self.files.try_lock()  # also held against this process's own running job
            if lock_file is None:
                other = self.files.running() or "of another process"
                raise JobRunningError(f"rebuild job {other} is still running")
            job = Job(uuid.uuid4().hex, cad_root, checkpoint, index_type, created=_now())
            try:
                self.files.prune()
                self.files.write(job)
                self.files.set_running(job.id)
            except BaseException:
                lock_file.close()
                raise
            self._jobs[job.id] = job
            self._lock_file = lock_file
        self._thread = threading.Thread(target=self._run, args=(job,), name=f"rebuild-{job.id[:8]}", daemon=True)
        self._thread.start()
        return job

    def join(self, timeout: float | None = None) -> None:
        """Waits for the running job's thread (tests, shutdown)."""
        if self._thread is not None:
            self._thread.join(timeout)

    def _save(self, job: Job) -> None:
        try:
            self.files.write(job)
        except OSError as exc:  # the job goes on; other processes see an older state
            log.warning("rebuild %s: could not write its state file: %s", job.id, exc)

    def _progress(self, job: Job):
        last = {"stage": None, "t": 0.0}

        def report(stage: str, done: int, total: int) -> None:
            job.stage, job.done, job.total = stage, done, total
            now = time.monotonic()
            if stage != last["stage"] or now - last["t"] >= self.progress_every or done == total:
                last["stage"], last["t"] = stage, now
                self._save(job)

        return report

    def _run(self, job: Job) -> None:
        job.status = "running"
        self._save(job)
        try:
            configure_threads(self.settings)
            new = build_serving_index(
                self.settings, job.cad_root, job.checkpoint, job.index_type, self._progress(job), swap_current=False
            )
            # the version is on disk before CURRENT moves: a kill between the two is recovered by get()
            job.version, job.stage = new.serving.version, "swapping"
            self._save(job)
            with self.swap_lock:
                old = self.holder.swap(new.serving)
                new.make_current()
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
            self._save(job)  # the final state is on disk before the lock is released
            with self._lock:
                try:
                    self.files.set_running(None)
                finally:
                    if self._lock_file is not None:
                        self._lock_file.close()
                        self._lock_file = None

