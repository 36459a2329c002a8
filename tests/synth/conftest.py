"""Shared tiny data of the scan tests: built once per session, read-only for the tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from synth.scans.presets import CATEGORY_SYNSETS


@pytest.fixture(scope="session")
def protocol_cads(tmp_path_factory) -> Path:
    """A procedural CAD database with 4 models of each of the 13 protocol categories."""
    from synth.cads.generate import generate_database

    root = tmp_path_factory.mktemp("protocol_cads") / "db"
    generate_database(root, 4 * len(CATEGORY_SYNSETS), seed=3,
                      categories=list(CATEGORY_SYNSETS.values()), workers=1)
    return root


@pytest.fixture(scope="session")
def tiny_seen_scans(protocol_cads, tmp_path_factory) -> Path:
    """A tiny ground-truth-box scans folder: 4 scenes, seed 11, seen protocol."""
    from synth.scans.simulate import run_scans

    out = tmp_path_factory.mktemp("tiny_seen_scans") / "scans"
    run_scans(protocol_cads, out, scenes=4, seed=11, protocol="seen", preset="tiny", workers=1)
    return out
