"""cadret.pool, the generators' and the index build's process pool: it must shut down inside a
server process (uvicorn installs SIGINT/SIGTERM handlers that forked workers inherit), and its
forked workers must not inherit an import lock another thread holds."""

from __future__ import annotations

import importlib
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from cadret.pool import worker_pool


def test_generate_database_finishes_under_inherited_signal_handlers(tmp_path):
    script = textwrap.dedent(
        f"""
        import signal, threading
        from synth.cads.generate import generate_database
        signal.signal(signal.SIGTERM, lambda *a: None)
        signal.signal(signal.SIGINT, lambda *a: None)
        t = threading.Thread(target=generate_database, daemon=True,
                             kwargs=dict(out={str(tmp_path / "db")!r}, count=80, seed=0, workers=2))
        t.start(); t.join(60)
        print("hung" if t.is_alive() else "finished")
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "finished", out.stderr
    assert (tmp_path / "db" / "catalog.json").is_file()


def _import_in_worker(name: str) -> str:
    return importlib.import_module(name).VALUE


@pytest.mark.skipif(sys.platform == "win32", reason="workers are forked")
def test_a_module_being_imported_by_another_thread_at_the_fork_does_not_hang_the_workers(tmp_path, monkeypatch):
    """A thread is inside a slow module's first import when the pool forks. Without ``preload``
    the workers inherit that module's import lock held by a thread they do not have and block
    on it for ever (what hung an admin rebuild while a request first imported trimesh); with it,
    the parent waits for the import to finish before forking and the workers find it loaded."""
    (tmp_path / "slow_import_mod.py").write_text("import time\ntime.sleep(1.5)\nVALUE = 'loaded'\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("slow_import_mod", None)
    importer = threading.Thread(target=importlib.import_module, args=("slow_import_mod",))
    importer.start()
    time.sleep(0.3)  # the other thread now holds the module's import lock
    assert "slow_import_mod" in sys.modules and not hasattr(sys.modules["slow_import_mod"], "VALUE")
    try:
        with worker_pool(2, preload=("slow_import_mod",)) as pool:
            assert pool.map_async(_import_in_worker, ["slow_import_mod"] * 4).get(timeout=30) == ["loaded"] * 4
    finally:
        importer.join()
        sys.modules.pop("slow_import_mod", None)
