"""A process pool (the generators, the index build's voxelisation) safe to start from a server process.

Workers are forked (cheap, no re-import) and reset SIGINT/SIGTERM to their defaults: a
fork of uvicorn (or any process with Python signal handlers) would otherwise inherit
handlers that swallow the pool's termination and hang its shutdown for ever. On a normal
exit the pool is closed and joined (workers leave by themselves); on an error it is
terminated.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
from collections.abc import Iterator


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # one BLAS/OpenMP thread per worker: the processes already use the cores
    os.environ["OMP_NUM_THREADS"] = "1"


@contextlib.contextmanager
def worker_pool(workers: int) -> Iterator[mp.pool.Pool]:
    """Yields a pool of ``workers`` processes; closes and joins it on exit."""
    methods = mp.get_all_start_methods()
    ctx = mp.get_context("fork") if "fork" in methods else mp.get_context()
    pool = ctx.Pool(workers, initializer=_init_worker)
    try:
        yield pool
    except BaseException:
        pool.terminate()
        pool.join()
        raise
    pool.close()
    pool.join()
