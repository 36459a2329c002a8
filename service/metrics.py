"""Prometheus metrics of one app (its own registry, so several apps can live in one process).

Under ``cadret serve`` with several processes, ``PROMETHEUS_MULTIPROC_DIR`` is set before any
process imports prometheus_client: every process then writes its values to files there, and
``/metrics`` (answered by whichever process) adds up the counters and histograms of all of
them. The index gauges keep one series per live process (label ``pid``), so a version that
has reached only some processes is visible as such.

The standard collectors: ``python_info`` (platform), ``process_*`` (CPU, memory, file
descriptors, start time) and ``python_gc_*``. With one process they describe it, unlabelled,
as every Prometheus client does. prometheus_client's multiprocess mode has no such series, so
there the answering process reads ``process_*`` of every live server process from /proc (label
``pid``; the live ones are those with a live-gauge file in the multiprocess folder) and adds
its own ``python_gc_*`` (label ``pid``: the collector reads only its own interpreter).
``cadret_admin_jobs{state}`` is read from the rebuild jobs' state files at each scrape, so
every process answers the same counts.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    GCCollector,
    Histogram,
    PlatformCollector,
    ProcessCollector,
    generate_latest,
)
from prometheus_client.core import GaugeMetricFamily, Metric

LATENCY_BUCKETS = (0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
# the queue wait and one encoder call are often well under the request latency's first bucket
FINE_BUCKETS = (0.0001, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256)
JOB_STATES = ("queued", "running", "succeeded", "failed")
_LIVE_FILE = re.compile(r"gauge_live\w*_(\d+)\.db")


def _with_pid(families, pid: int) -> list[Metric]:
    """Returns copies of metric families with a ``pid`` label on every sample."""
    out = []
    for family in families:
        copy = Metric(family.name, family.documentation, family.type, family.unit)
        for s in family.samples:
            copy.add_sample(s.name, {**s.labels, "pid": str(pid)}, s.value, s.timestamp, s.exemplar)
        out.append(copy)
    return out


class _ServerProcesses:
    """process_* of every live server process of a multiprocess session (label ``pid``)."""

    def __init__(self, folder: str) -> None:
        self.folder = folder

    def pids(self) -> list[int]:
        found = {int(m.group(1)) for name in os.listdir(self.folder) if (m := _LIVE_FILE.fullmatch(name))}
        return sorted(p for p in found | {os.getpid()} if os.path.exists(f"/proc/{p}"))

    def collect(self):
        for pid in self.pids():
            yield from _with_pid(ProcessCollector(pid=lambda p=pid: p, registry=None).collect(), pid)
        yield from _with_pid(GCCollector(registry=CollectorRegistry()).collect(), os.getpid())


class _JobStates:
    """``cadret_admin_jobs{state}``: the admin jobs in each state, read at scrape time."""

    def __init__(self, states: Callable[[], dict[str, int]]) -> None:
        self.states = states

    def collect(self):
        counts = self.states()
        family = GaugeMetricFamily("cadret_admin_jobs", "admin (rebuild) jobs in each state, "
                                   "among the last 100 kept", labels=["state"])
        for state in JOB_STATES:
            family.add_metric([state], counts.get(state, 0))
        yield family


class ServiceMetrics:
    """Request counts and latencies by route and status, encoder batch sizes, index size/version."""

    def __init__(self) -> None:
        self.multiprocess = bool(os.environ.get("PROMETHEUS_MULTIPROC_DIR"))
        self._info_labels: tuple | None = None
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter(
            "cadret_http_requests", "HTTP requests", ["method", "route", "status"], registry=r
        )
        self.latency = Histogram(
            "cadret_http_request_duration_seconds",
            "HTTP request latency",
            ["method", "route", "status"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.batch_size = Histogram(
            "cadret_encoder_batch_size", "objects per encoder call", buckets=BATCH_BUCKETS, registry=r
        )
        self.batch_seconds = Histogram(
            "cadret_encoder_batch_duration_seconds", "encoder call and its FAISS searches, per batch",
            buckets=LATENCY_BUCKETS, registry=r
        )
        self.queue_wait = Histogram(
            "cadret_encoder_queue_wait_seconds",
            "per request: its objects entering the encoder queue (body parsed, grids made) to the "
            "start of the encoder call that embeds them", buckets=FINE_BUCKETS, registry=r,
        )
        self.encode_seconds = Histogram(
            "cadret_encoder_compute_seconds", "the encoder's forward pass alone, per batch",
            buckets=FINE_BUCKETS, registry=r,
        )
        self.objects = Counter("cadret_retrieved_objects", "objects retrieved", registry=r)
        self.index_size = Gauge(
            "cadret_index_size", "CADs in the live index", registry=r, multiprocess_mode="liveall"
        )
        self.index_info = Gauge(
            "cadret_index_info",
            "the live index (value 1): version, type, checkpoint trained or not",
            ["version", "index_type", "checkpoint_trained"],
            registry=r,
            multiprocess_mode="liveall",
        )
        self.index_swaps = Counter("cadret_index_swaps", "index versions swapped in", registry=r)
        self.rebuilds = Counter("cadret_rebuild_jobs", "finished rebuild jobs", ["status"], registry=r)
        self.rollbacks = Counter("cadret_index_rollbacks", "admin rollbacks that made a stored version live",
                                 registry=r)
        self.snapshot_imports = Counter("cadret_snapshot_imports", "uploaded index snapshots, by result",
                                        ["result"], registry=r)
        self._job_states: _JobStates | None = None
        if not self.multiprocess:
            ProcessCollector(registry=r)
            PlatformCollector(registry=r)
            GCCollector(registry=r)
        # (method, route, status) -> its (requests, latency) series: ``labels()`` looks each up
        # under a lock and converts the values, twice per request otherwise
        self._request_series: dict[tuple[str, str, int], tuple] = {}

    def observe_request(self, method: str, route: str, status: int, seconds: float) -> None:
        """Counts one HTTP request and its latency under its method, route template and status."""
        key = (method, route, status)
        series = self._request_series.get(key)
        if series is None:
            labels = (method, route, str(status))
            series = self._request_series.setdefault(
                key, (self.requests.labels(*labels), self.latency.labels(*labels)))
        series[0].inc()
        series[1].observe(seconds)

    def observe_encoder(self, waits: list[float], encode_seconds: float) -> None:
        """Records one encoder call: each request's queue wait, and the forward pass's time."""
        for w in waits:
            self.queue_wait.observe(w)
        self.encode_seconds.observe(encode_seconds)

    def set_index(self, version: str, size: int, index_type: str, trained: bool) -> None:
        """Publishes the live index."""
        labels = (version, index_type, str(bool(trained)).lower())
        if self.multiprocess:
            # the values live in files: clear() would not reach them, so the old series drops to 0
            if self._info_labels is not None and self._info_labels != labels:
                self.index_info.labels(*self._info_labels).set(0)
        else:
            self.index_info.clear()
        self._info_labels = labels
        self.index_info.labels(*labels).set(1)
        self.index_size.set(size)

    def watch_jobs(self, states: Callable[[], dict[str, int]]) -> None:
        """Publishes ``cadret_admin_jobs{state}`` from ``states()`` (state -> jobs) at each scrape."""
        self._job_states = _JobStates(states)
        if not self.multiprocess:
            self.registry.register(self._job_states)

    def render(self) -> tuple[bytes, str]:
        """Returns the exposition text (of all processes, in multiprocess mode) and its type."""
        if self.multiprocess:
            from prometheus_client import multiprocess

            registry = CollectorRegistry()
            multiprocess.MultiProcessCollector(registry)
            PlatformCollector(registry=registry)
            registry.register(_ServerProcesses(os.environ["PROMETHEUS_MULTIPROC_DIR"]))
            if self._job_states is not None:
                registry.register(self._job_states)
            return generate_latest(registry), CONTENT_TYPE_LATEST
        return generate_latest(self.registry), CONTENT_TYPE_LATEST

    def close(self) -> None:
        """At shutdown: in multiprocess mode, drops this process's live gauges from the files."""
        if self.multiprocess:
            from prometheus_client import multiprocess

            multiprocess.mark_process_dead(os.getpid())


class MetricsMiddleware:
    """Pure ASGI middleware timing every HTTP request by route template and status.

    ``routes``: the app's routes, for requests FastAPI's routing leaves without a ``route``
    in the scope (its own `/docs` and `/openapi.json` are plain Starlette routes)."""

    def __init__(self, app, metrics: ServiceMetrics, routes=()) -> None:
        self.app = app
        self.metrics = metrics
        self.routes = list(routes)

    def _template(self, scope) -> str:
        route = scope.get("route")
        if route is None:
            from starlette.routing import Match

            route = next((r for r in self.routes if r.matches(scope)[0] == Match.FULL), None)
        # the template (/cads/{synset}/{model_id}), never the raw path: bounded label values
        return getattr(route, "path", None) or "unmatched"

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = {"code": 500}

        async def send_wrapper(message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            self.metrics.observe_request(scope.get("method", ""), self._template(scope), status["code"],
                                         time.perf_counter() - start)

