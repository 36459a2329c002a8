"""kill -9 during rebuilds: does every restart come up ready on a checksum-valid index, with
nothing left behind and the killed job's status true? (issue #21: the kill loop)

    .venv/bin/python bench/probe_kill_rebuild.py --cads DIR --cads-b DIR --cache DIR
        [--kills 50] [--seed 0] [--max-delay 3]

First one rebuild onto ``--cads-b`` runs to its end, so the voxel and embedding caches hold
both folders. Each round then starts a real `cadret serve` (one process, admin token set,
``--cads-b``'s parent allowed), waits until ready, asks for a rebuild onto the other CAD folder
with another index type (folders alternate, types cycle flat / hnsw / ivf, so each rebuild
builds and persists a new version from the caches instead of loading one), and SIGKILLs the
server after a seeded random delay in [0, ``--max-delay``] s, so that the kills land in the
build, the validation, the persist and the swap. The next round's start is the
restart under test; it passes when: the server is ready within 10 minutes; the store's
CURRENT loads with every checksum verified (``IndexStore.load``) and is the version served;
no ``.tmp-*`` folder and no version written after CURRENT last moved are left (startup
cleaning); the killed job reads ``succeeded`` exactly when its version is live, else
``failed``. Prints survived / kills and what failed.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.serving import free_port, wait_ready  # noqa: E402

TOKEN = "kill-loop-token"


def start(args, port: int) -> subprocess.Popen:
    env = dict(os.environ, CADRET_PROCESSES="1", CADRET_LOG_LEVEL="warning", CADRET_CAD_ROOT=str(args.cads),
               CADRET_CACHE_DIR=str(args.cache), CADRET_ADMIN_TOKEN=TOKEN,
               CADRET_ALLOWED_ROOTS=f"{args.cads.parent},{args.cads_b.parent}", PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "cadret", "serve", "--port", str(port)], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)


def check_restart(args, http: httpx.Client, job_id: str | None, at_kill: str | None) -> list[str]:
    """Returns what is wrong with the store and the service just after a restart; ``at_kill``
    is the store's CURRENT when the server was killed (the restart may move it back to the
    configured folder's version)."""
    from index.store import IndexStore

    problems = []
    store = IndexStore(args.cache / "index")
    current = store.current_version()
    try:
        store.load()  # every checksum verified
    except Exception as exc:  # noqa: BLE001 - any failure is what this probe reports
        problems.append(f"CURRENT {current} does not load: {exc}")
    served = http.get("/health/ready").json().get("index_version")
    if served != current:
        problems.append(f"serves {served}, CURRENT is {current}")
    leftovers = [p.name for p in store.versions_dir.glob(".tmp-*")]
    moved = store.current_file.stat().st_mtime_ns
    orphans = [v for v in store.list_versions()
               if v != current and (store.versions_dir / v).stat().st_mtime_ns > moved]
    if leftovers or orphans:
        problems.append(f"left behind: {leftovers + orphans}")
    if job_id is not None:
        job = http.get(f"/index/jobs/{job_id}", headers={"Authorization": f"Bearer {TOKEN}"}).json()
        live = job.get("version") == at_kill and job.get("version") is not None
        if job.get("status") not in ("succeeded", "failed") or (job["status"] == "succeeded") != live:
            problems.append(f"job {job_id[:8]} reads {job.get('status')} with version {job.get('version')}, "
                            f"CURRENT at the kill {at_kill}")
    return problems


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cads", type=Path, required=True, help="the configured CAD folder")
    ap.add_argument("--cads-b", type=Path, required=True, help="the other folder rebuilds alternate with")
    ap.add_argument("--cache", type=Path, required=True, help="CADRET_CACHE_DIR (its index store is probed)")
    ap.add_argument("--kills", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-delay", type=float, default=3.0, help="latest kill after the rebuild request, s")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    from index.store import IndexStore

    survived, failures, job_id, at_kill, outcomes = 0, [], None, None, {"succeeded": 0, "failed": 0}
    stages: dict[str, int] = {}  # the stage each killed job had reached
    auth = {"Authorization": f"Bearer {TOKEN}"}
    proc = start(args, port)
    with httpx.Client(base_url=base, timeout=30) as http:
        wait_ready(proc, port, "server", timeout=600)
        warm = http.post("/index/rebuild", json={"cad_root": str(args.cads_b)}, headers=auth).json()["id"]
        while http.get(f"/index/jobs/{warm}", headers=auth).json()["status"] not in ("succeeded", "failed"):
            time.sleep(0.5)
        for kill in range(args.kills + 1):
            try:
                wait_ready(proc, port, "server", timeout=600)
                if kill:  # this start is the restart after kill number `kill`
                    problems = check_restart(args, http, job_id, at_kill)
                    if problems:
                        failures.append((kill, problems))
                    else:
                        survived += 1
                    if job_id is not None:
                        status = http.get(f"/index/jobs/{job_id}", headers=auth)
                        outcomes[status.json()["status"]] = outcomes.get(status.json()["status"], 0) + 1
                        stages[status.json()["stage"]] = stages.get(status.json()["stage"], 0) + 1
            except RuntimeError as exc:
                failures.append((kill, [str(exc)]))
            if kill == args.kills:
                break
            target = {"cad_root": str(args.cads_b if kill % 2 == 0 else args.cads),
                      "index_type": ("flat", "hnsw", "ivf")[kill % 3]}
            r = http.post("/index/rebuild", json=target, headers=auth)
            if r.status_code == 503:  # ready a moment before the startup thread ends: once more
                time.sleep(0.5)
                r = http.post("/index/rebuild", json=target, headers=auth)
            job_id = r.json()["id"] if r.status_code == 202 else None
            if job_id is None:
                failures.append((kill + 1, [f"rebuild refused: {r.status_code} {r.text[:200]}"]))
            time.sleep(rng.uniform(0.0, args.max_delay))
            proc.kill()
            proc.wait()
            at_kill = IndexStore(args.cache / "index").current_version()
            proc = start(args, port)
        proc.terminate()
        proc.wait(60)
    print(f"kill -9 during rebuilds: {survived} of {args.kills} restarts ready on a checksum-valid CURRENT with "
          f"nothing left behind and a true job status (killed jobs read: {outcomes}; their stages: {stages})")
    for kill, problems in failures:
        print(f"  after kill {kill}: {'; '.join(problems)}")
    return 0 if survived == args.kills else 1


if __name__ == "__main__":
    raise SystemExit(main())
