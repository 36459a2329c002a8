"""Large /retrieve bodies parsed in a worker process, so the event loop stays free (issue #21 F7).

Parsing a body of points as a JSON list (24 MB for 900k points) takes most of a second of
CPU, and in a thread of the server process it holds the GIL all along: every other request,
``/health/live`` included, waits. ``BodyParser`` hands such bodies to one worker process,
which runs the same parse (``parse`` is the route's ``parse_body``: a JSON body, or a multipart
body's request part and file parts) and then replaces each
long list of numbers by the numpy array the query code would make of it (``compact``), so the
request comes back pickled: arrays are copied, not rebuilt one number at a time. A client
mistake comes back as the same ServiceError (status, code, message, field, details).
"""

from __future__ import annotations

import asyncio
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from service.errors import ServiceError
from service.schemas import DenseVoxels, MeshObject, PointsObject, SparseVoxels, VoxelObject


def _array(values, dtype):
    """Returns ``values`` as an array of ``dtype``, or the list itself where the query code's
    own conversion would fail (its error message is kept that way)."""
    if not isinstance(values, list):
        return values
    try:
        return np.asarray(values, dtype=dtype)
    except (OverflowError, ValueError):  # beyond int64, ragged lists
        return values


def compact(request):
    """Replaces the number lists of ``request``'s objects by the arrays ``service.query`` makes
    of them with ``np.asarray`` (float64 coordinates, int64 indices); returns the request."""
    for obj in request.objects:
        if isinstance(obj, PointsObject):
            obj.points = _array(obj.points, np.float64)
        elif isinstance(obj, MeshObject):
            obj.mesh.vertices = _array(obj.mesh.vertices, np.float64)
            obj.mesh.faces = _array(obj.mesh.faces, np.int64)
        elif isinstance(obj, VoxelObject):
            if isinstance(obj.voxels, SparseVoxels):
                obj.voxels.indices = _array(obj.voxels.indices, np.int64)
            elif isinstance(obj.voxels, DenseVoxels):
                obj.voxels.dense = _array(obj.voxels.dense, np.int64)
    return request


def _parse_in_worker(parse, args):  # pragma: no cover - runs in the worker process
    try:
        return "ok", compact(parse(*args))
    except ServiceError as exc:
        return "error", (exc.status, exc.code, exc.message, exc.field, exc.details)


class BodyParser:
    """Parses raw bodies with ``parse`` (a module-level function, so that it pickles) in one
    worker process (started at the first body)."""

    def __init__(self, parse) -> None:
        self.parse = parse
        self._pool: ProcessPoolExecutor | None = None

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            # spawn: a fresh interpreter, none of the server's threads or torch state forked
            self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        return self._pool

    async def __call__(self, *args):
        """Returns ``parse(*args)``, the request compacted; raises the ServiceError of a bad body."""
        loop = asyncio.get_running_loop()
        try:
            kind, value = await loop.run_in_executor(self._executor(), _parse_in_worker, self.parse, args)
        except BrokenProcessPool:  # the worker died (killed, out of memory): parse here, a new one next time
            self._pool = None
            return await asyncio.to_thread(self.parse, *args)
        if kind == "error":
            status, code, message, field, details = value
            error = ServiceError(message, field, details)
            error.status, error.code = status, code
            raise error
        return value

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
