"""Shared fixtures: a small real synthetic CAD database, a seeded untrained checkpoint, a warm cache.

Everything is real: synth.cads meshes, the geometry voxeliser, the torch encoder, FAISS.
The session builds the index once into ``warm_cache``; each test copies that cache, so an
app start is a warm load (well under a second) unless the test wants otherwise.
"""

from __future__ import annotations

import base64
import shutil
import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="session")
def cad_db(tmp_path_factory) -> Path:
    from synth.cads import generate_database

    root = tmp_path_factory.mktemp("cads") / "db-a"
    generate_database(root, count=48, seed=0, workers=1)
    return root


@pytest.fixture(scope="session")
def cad_db_b(tmp_path_factory) -> Path:
    """A second, different database (the target of rebuilds), under its own allowed root."""
    from synth.cads import generate_database

    root = tmp_path_factory.mktemp("allowed") / "db-b"
    generate_database(root, count=40, seed=7, workers=1)
    return root


@pytest.fixture(scope="session")
def checkpoint_dir(tmp_path_factory) -> Path:
    import torch

    from model.checkpoint import save_checkpoint
    from model.encoder import Encoder, EncoderConfig

    path = tmp_path_factory.mktemp("ckpt") / "untrained-fast-seed0"
    torch.manual_seed(0)
    save_checkpoint(path, Encoder(EncoderConfig(arch="fast")), {"trained": False, "seed": 0})
    return path


@pytest.fixture(scope="session")
def warm_cache(tmp_path_factory, cad_db, checkpoint_dir) -> Path:
    """A cache folder holding the voxels, embeddings and persisted index of ``cad_db``."""
    from service.serving_index import build_serving_index
    from service.settings import Settings

    cache = tmp_path_factory.mktemp("warm") / "cache"
    settings = Settings(cad_root=cad_db, checkpoint=checkpoint_dir, cache_dir=cache, torch_threads=2)
    build_serving_index(settings, cad_db, checkpoint_dir, "flat")
    return cache


@pytest.fixture
def cache_dir(tmp_path, warm_cache) -> Path:
    """A private copy of the warm cache."""
    dst = tmp_path / "cache"
    shutil.copytree(warm_cache, dst)
    return dst


@pytest.fixture
def make_settings(cad_db, checkpoint_dir, cache_dir):
    from service.settings import Settings

    def make(**overrides) -> Settings:
        base = dict(cad_root=cad_db, checkpoint=checkpoint_dir, cache_dir=cache_dir, torch_threads=2,
                    max_wait_ms=1.0)
        base.update(overrides)
        return Settings(**base)

    return make


@pytest.fixture
def make_client(make_settings):
    """Returns a factory of started TestClients (lifespan run, index live)."""
    from fastapi.testclient import TestClient

    from service.app import create_app, wait_ready

    clients = []

    def make(settings=None, ready: bool = True, **overrides):
        app = create_app(settings or make_settings(**overrides))
        client = TestClient(app, raise_server_exceptions=False)
        client.__enter__()
        clients.append(client)
        if ready:
            wait_ready(app, timeout=120)
        return client

    yield make
    for c in clients:
        c.__exit__(None, None, None)


@pytest.fixture
def client(make_client):
    return make_client()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def make_live_server(make_settings):
    """Returns a factory of real uvicorn servers (`running_server`), each on a free port; a call
    (settings overrides as keywords; ``as_served=True``: configured as `cadret serve`) returns
    its base URL once ``/health/ready`` answers 200."""
    from contextlib import ExitStack

    with ExitStack() as stack:
        yield lambda as_served=False, **overrides: stack.enter_context(
            running_server(make_settings(**overrides), as_served=as_served))


# ---------------------------------------------------------------- request helpers
def cad_voxels(cad_db: Path, cad_id: str):
    """Returns the CadVoxels of one database CAD, voxelised as the index voxelises it."""
    from geometry import GridSpec
    from readers.voxel_cache import voxelize_cad

    synset, model_id = cad_id.split("/")
    return voxelize_cad(cad_db / synset / model_id / "models" / "model_normalized.obj", GridSpec())


def packed_object(occupancy: np.ndarray, scale) -> dict:
    data = base64.b64encode(np.packbits(occupancy.reshape(-1)).tobytes()).decode()
    return {"voxels": {"packed": data}, "resolution": int(occupancy.shape[0]), "scale": [float(s) for s in scale]}


def voxel_center_points(occupancy: np.ndarray, extents, rotation, center) -> np.ndarray:
    """Returns (M, 3) world points at the centres of the occupied voxels of a grid in a box."""
    from geometry import GridSpec

    centers = GridSpec(resolution=occupancy.shape[0]).voxel_centers(extents)[occupancy]  # (M, 3)
    return centers @ np.asarray(rotation).T + np.asarray(center)


@contextmanager
def running_server(settings, timeout: float = 60.0, as_served: bool = False):
    """Runs the app of ``settings`` under a real uvicorn server in a thread, on a free port;
    yields its base URL once /health/ready answers 200, and stops it on exit.

    ``as_served``: the server `cadret serve` runs in each process (service.supervisor: the
    header deadline's protocol, the drain and grace of its shutdown) instead of a plain one;
    off by default, as its stop drains for CADRET_DRAIN_S first."""
    import httpx
    import uvicorn

    from service.app import create_app
    from service.supervisor import draining_server, server_config

    port = free_port()
    app = create_app(settings)
    if as_served:
        served = settings.model_copy(update={"host": "127.0.0.1", "port": port, "log_level": "warning"})
        server = draining_server(app, server_config(app, served))
    else:
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{port}"
    deadline = time.time() + timeout
    try:
        with httpx.Client(timeout=2) as http:  # one client: a bare httpx.get builds a TLS context each time
            while True:
                try:
                    if http.get(base + "/health/ready").status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.time() > deadline or not thread.is_alive():
                    raise AssertionError("uvicorn did not become ready")
                time.sleep(0.05)
        yield base
    finally:
        server.should_exit = True
        thread.join(30 if as_served else 10)


def wait_until(predicate, timeout: float = 60.0, what: str = "condition"):
    """Returns ``predicate()``'s first truthy value, polled every 50 ms; AssertionError after
    ``timeout`` seconds naming ``what``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="session")
def helpers():
    """The request helpers above, as a fixture (test modules cannot import conftest)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        cad_voxels=cad_voxels, packed_object=packed_object, voxel_center_points=voxel_center_points,
        free_port=free_port, running_server=running_server, wait_until=wait_until,
    )


@pytest.fixture(scope="session")
def db_ids(cad_db) -> list[str]:
    from readers.shapenet import read_catalog

    return [e.cad_id for e in read_catalog(cad_db)]
