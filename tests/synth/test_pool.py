"""The generators' process pool must shut down inside a server process (uvicorn installs
SIGINT/SIGTERM handlers that forked workers inherit)."""

from __future__ import annotations

import subprocess
import sys
import textwrap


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
