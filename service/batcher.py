"""Micro-batching: concurrent requests' objects embedded together in one encoder call.

Requests put their grids on a queue. When an encoder worker is free, the batcher takes
everything waiting (up to ``max_batch`` objects); if that is less than ``max_batch`` it waits
up to ``max_wait_ms`` for more requests to arrive, and runs the encoder once, in one of
``workers`` dedicated encoder threads (the event loop stays free). A batch is only collected
when a worker is free, so while every worker runs, new requests queue up and form the next
batch: under load batches fill by themselves, with no wait. The wait (default 0) only trades
latency for larger batches when requests trickle in while a worker idles. Items are grouped
by encoder: during an index swap, a request is always embedded by the encoder of the index
snapshot it holds.

Why several workers: on CPU, W single-threaded encoder calls side by side embed more objects
per second than one call with W torch threads, since a torch parallel region waits for its
slowest thread (docs/benchmarks/service.md).

An item may carry ``SearchParams`` (its index snapshot, k and filters): the worker thread then
also searches, with one FAISS call for all items of the batch that share an index and k and
have no filter, so the event loop never runs a search.

Inline (``workers=0``): the encoder and the search run in the event loop's own thread, which
they block for the length of one call; what a process with one core should do, since each
hand-off to a worker thread costs a cross-core wake-up (docs/benchmarks/service.md). Requests
that arrive while a call runs wait in the socket buffers; the batcher then lets the loop run
``INLINE_YIELDS`` iterations that bring no new request before the next call takes them all.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

# (encoder, occupancy (B, R, R, R) bool, scale (B, 3) float32) -> (B, E) float32
EmbedFn = Callable[[object, np.ndarray, np.ndarray], np.ndarray]


def embed_batch(encoder, occupancy: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """The service's EmbedFn: one encoder call for the whole batch, on the encoder's device."""
    from model.encoder import embed_numpy

    return embed_numpy(encoder, occupancy, scale, batch_size=max(1, len(occupancy)), device=encoder.device)


@dataclass(frozen=True)
class SearchParams:
    """What to search for an item's embeddings: ``index.search(emb, k, allowed=, excluded=)``."""

    index: object
    k: int
    allowed: np.ndarray | None = None
    excluded: np.ndarray | None = None


@dataclass
class _Item:
    encoder: object
    occupancy: np.ndarray  # (n, R, R, R) bool
    scale: np.ndarray  # (n, 3) float32
    future: asyncio.Future = field(repr=False)
    search: SearchParams | None = None
    queued: float = field(default_factory=time.perf_counter)  # when it entered the queue


def _embed_and_search(embed_fn: EmbedFn, encoder: object, occ: np.ndarray, scale: np.ndarray,
                      items: list[_Item], pin_threads: Callable[[str], None] | None = None) -> tuple[list, float]:
    """Runs in the encoder thread: one encoder call, then the items' searches, unfiltered ones
    grouped into one call per (index, k). Returns per item its embeddings, or
    (embeddings, scores, rows) when it asked for a search, or the exception its search raised;
    and the seconds the encoder call alone took.

    ``pin_threads("encoder")`` / ``pin_threads("search")`` run before each part: torch and
    FAISS share the calling thread's OpenMP thread count (a torch call resets what
    faiss.omp_set_num_threads set), so each is pinned right before it runs."""
    if pin_threads is not None:
        pin_threads("encoder")
    start = time.perf_counter()
    emb = embed_fn(encoder, occ, scale)
    encode_seconds = time.perf_counter() - start
    if pin_threads is not None and any(i.search is not None for i in items):
        pin_threads("search")
    bounds = list(itertools.accumulate((len(i.occupancy) for i in items), initial=0))
    out: list = [emb[bounds[j]:bounds[j + 1]] for j in range(len(items))]
    groups: dict[tuple[int, int], list[int]] = {}
    for j, item in enumerate(items):
        s = item.search
        if s is None:
            continue
        if s.allowed is None and s.excluded is None:
            groups.setdefault((id(s.index), s.k), []).append(j)
        else:
            try:
                out[j] = (out[j], *s.index.search(out[j], s.k, allowed=s.allowed, excluded=s.excluded))
            except Exception as exc:  # this item's own search: only its request fails
                out[j] = exc
    for members in groups.values():
        s = items[members[0]].search
        queries = np.concatenate([out[j] for j in members], axis=0)
        try:
            scores, rows = s.index.search(queries, s.k)
        except Exception as exc:
            for j in members:
                out[j] = exc
            continue
        start = 0
        for j in members:
            n = len(out[j])
            out[j] = (out[j], scores[start:start + n], rows[start:start + n])
            start += n
    return out, encode_seconds


INLINE_YIELDS = 2
"""Inline batcher: loop iterations without a new request after which a batch goes."""


class MicroBatcher:
    """Batches ``embed`` calls from concurrent coroutines into few encoder calls.

    Args:
        embed_fn: the encoder call, run in one worker thread.
        max_batch: most objects per encoder call (a single larger request runs alone).
        max_wait_ms: how long a free worker waits for more requests when what is queued is less
            than ``max_batch`` objects (0: take what is queued and go).
        on_batch: called with (objects, seconds) after each encoder call (metrics).
        on_timing: called with (queue waits of the batch's requests, seconds of the encoder's
            forward pass alone) after each encoder call (metrics: queue vs compute time).
        thread_init: run once in each encoder thread (thread counts are per thread in OpenMP).
        workers: encoder threads, i.e. encoder calls that may run at the same time; 0: no
            thread, the encoder runs in the event loop's own thread (module docstring, "Inline").
        pin_threads: called with "encoder" / "search" in the thread running a batch, before each part.
    """

    def __init__(
        self,
        embed_fn: EmbedFn,
        max_batch: int = 64,
        max_wait_ms: float = 0.0,
        on_batch: Callable[[int, float], None] | None = None,
        on_timing: Callable[[list[float], float], None] | None = None,
        thread_init: Callable[[], None] | None = None,
        workers: int = 1,
        pin_threads: Callable[[str], None] | None = None,
    ) -> None:
        if workers < 0:
            raise ValueError(f"`workers` must be >= 0, got {workers}")
        if max_batch < 1:
            raise ValueError(f"`max_batch` must be >= 1, got {max_batch}")
        if max_wait_ms < 0:
            raise ValueError(f"`max_wait_ms` must be >= 0, got {max_wait_ms}")
        self.embed_fn = embed_fn
        self.max_batch = int(max_batch)
        self.max_wait = float(max_wait_ms) / 1000.0
        self.on_batch = on_batch
        self.on_timing = on_timing
        self.workers = int(workers)
        self.pin_threads = pin_threads
        self.calls = 0  # encoder calls made (for tests and benchmarks)
        self.max_concurrent = 0  # most encoder calls that ran at the same time (for tests)
        self._queue: asyncio.Queue[_Item] | None = None
        self._task: asyncio.Task | None = None
        self._free: asyncio.Semaphore | None = None  # free encoder workers
        self.inline = self.workers == 0
        self._executor = None if self.inline else ThreadPoolExecutor(
            max_workers=self.workers, thread_name_prefix="cadret-encoder", initializer=thread_init
        )
        self._pending: list[_Item] = []  # taken from the queue, not yet in a batch
        self._running: dict[asyncio.Task, list[_Item]] = {}  # batches in the encoder threads

    async def start(self) -> None:
        """Starts the worker on the running event loop."""
        if self._task is None:
            self._queue = asyncio.Queue()
            self._free = asyncio.Semaphore(max(1, self.workers))
            self._task = asyncio.get_running_loop().create_task(self._run())

    async def stop(self) -> None:
        """Stops the worker; waiting requests get a RuntimeError."""
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        for task in list(self._running):
            task.cancel()
        waiting = self._pending + [i for batch in self._running.values() for i in batch]
        for item in waiting:
            if not item.future.done():
                item.future.set_exception(RuntimeError("service is shutting down"))
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)

    async def embed(self, encoder: object, occupancy: np.ndarray, scale: np.ndarray,
                    search: SearchParams | None = None):
        """Returns the (n, E) embeddings of ``occupancy`` (n, R, R, R) bool and ``scale`` (n, 3);
        with ``search``, (embeddings, scores (n, k), rows (n, k)) of ``search.index.search``."""
        if self._queue is None:
            raise RuntimeError("MicroBatcher.start() was not called")
        future = asyncio.get_running_loop().create_future()
        self._queue.put_nowait(_Item(encoder, occupancy, np.asarray(scale, np.float32), future, search))
        return await future

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        queue, free = self._queue, self._free
        if queue is None or free is None:
            raise RuntimeError("MicroBatcher.start() was not called")
        while True:
            await free.acquire()  # a batch is collected only when a worker can take it
            try:
                if not self._pending:
                    self._pending.append(await queue.get())
                await self._gather(loop, queue)
            except BaseException:
                free.release()
                raise
            batch = self._take_batch()
            task = loop.create_task(self._process(loop, batch))
            self._running[task] = batch
            self.max_concurrent = max(self.max_concurrent, len(self._running))
            task.add_done_callback(self._finished)

    def _finished(self, task: asyncio.Task) -> None:
        self._running.pop(task, None)
        if self._free is not None:
            self._free.release()

    async def _gather(self, loop: asyncio.AbstractEventLoop, queue: asyncio.Queue) -> None:
        """Adds everything queued to the pending items, and waits up to ``max_wait`` for more
        while the first item's batch holds fewer than ``max_batch`` objects."""
        deadline = loop.time() + self.max_wait
        idle = 0
        while self._count(self._pending[0].encoder) < self.max_batch:
            try:
                self._pending.append(queue.get_nowait())
                idle = 0
                continue
            except asyncio.QueueEmpty:
                pass
            if self.inline and idle < INLINE_YIELDS:
                # requests that arrived while the last batch ran are read and parsed by the loop
                # in the next iterations: let it run them before the encoder blocks it again
                idle += 1
                await asyncio.sleep(0)
                continue
            remaining = deadline - loop.time()
            if remaining <= 0:
                break
            try:
                self._pending.append(await asyncio.wait_for(queue.get(), remaining))
            except TimeoutError:
                break

    def _count(self, encoder: object) -> int:
        return sum(len(i.occupancy) for i in self._pending if i.encoder is encoder)

    def _take_batch(self) -> list[_Item]:
        """Removes and returns the next batch: items of the first item's encoder, up to max_batch."""
        first = self._pending[0]
        batch, rest, total = [], [], 0
        for item in self._pending:
            fits = total == 0 or total + len(item.occupancy) <= self.max_batch
            if item.encoder is first.encoder and fits:
                batch.append(item)
                total += len(item.occupancy)
            else:
                rest.append(item)
        self._pending = rest
        return batch

    async def _call(self, loop: asyncio.AbstractEventLoop, live: list[_Item], occ: np.ndarray,
                    scale: np.ndarray) -> tuple[list, float]:
        if self.inline:
            return _embed_and_search(self.embed_fn, live[0].encoder, occ, scale, live, self.pin_threads)
        return await loop.run_in_executor(self._executor, _embed_and_search, self.embed_fn, live[0].encoder,
                                          occ, scale, live, self.pin_threads)

    async def _process(self, loop: asyncio.AbstractEventLoop, batch: list[_Item]) -> None:
        live = [i for i in batch if not i.future.done()]  # a client may have gone away
        if not live:
            return
        occ = np.concatenate([i.occupancy for i in live], axis=0)  # (B, R, R, R)
        scale = np.concatenate([i.scale for i in live], axis=0)  # (B, 3)
        start = time.perf_counter()
        # observed once the call succeeds: a request retried alone counts its whole wait, once
        waits = [start - i.queued for i in live]
        try:
            results, encode_seconds = await self._call(loop, live, occ, scale)
        except Exception as exc:
            if len(live) == 1:
                live[0].future.done() or live[0].future.set_exception(exc)
                return
            # one request's objects broke the batch: each request again alone, so only its own fails
            for item in live:
                await self._process(loop, [item])
            return
        self.calls += 1
        if self.on_batch is not None:
            self.on_batch(len(occ), time.perf_counter() - start)
        if self.on_timing is not None:
            self.on_timing(waits, encode_seconds)
        for item, result in zip(live, results, strict=True):
            if item.future.done():
                continue
            if isinstance(result, Exception):
                item.future.set_exception(result)
            else:
                item.future.set_result(result)
