"""Fixtures: the real sample data of ../shared/realdata (skipped cleanly when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
REALDATA = REPO_ROOT.parent / "shared" / "realdata"


@pytest.fixture(scope="session")
def realdata() -> Path:
    """The ../shared/realdata folder; skips the test when it is absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"real sample data not found at {REALDATA} (../shared/realdata from the repo root)")
    return REALDATA


@pytest.fixture(scope="session")
def shapenet_models(realdata: Path) -> list[Path]:
    """The model_normalized.obj files of the ShapeNet v2 samples."""
    models = sorted((realdata / "shapenet-v2").glob("*/*/models/model_normalized.obj"))
    if not models:
        pytest.skip(f"no ShapeNet v2 sample under {realdata / 'shapenet-v2'}")
    return models


@pytest.fixture(scope="session")
def scene_dir(realdata: Path) -> Path:
    """The ScanNet sample scene scene0000_00."""
    path = realdata / "scannet" / "scene0000_00"
    if not (path / "scene0000_00_vh_clean_2.ply").is_file():
        pytest.skip(f"ScanNet sample scene not found at {path}")
    return path
