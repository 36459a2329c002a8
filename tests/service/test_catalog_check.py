"""A warm start serves the stored index of its CAD folder at once and compares the folder's
content after ready (CADRET_CATALOG_CHECK=background): an unchanged folder is reported current,
a changed one is rebuilt in the background and swapped in; `startup` keeps the check first."""

from __future__ import annotations

import shutil

import httpx


def _catalog(cad_db, tmp_path, drop: int = 1):
    """Returns a copy of ``cad_db`` without its last ``drop`` models and the dropped folders."""
    from readers.shapenet import read_catalog

    root = tmp_path / "catalog"
    shutil.copytree(cad_db, root)
    dropped = []
    for e in (read_catalog(root)[-drop:] if drop else []):
        folder = root / e.synset / e.model_id
        kept = tmp_path / "dropped" / e.synset / e.model_id
        kept.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(folder, kept)
        dropped.append((kept, folder))
    return root, dropped


def _ready(base):
    r = httpx.get(base + "/health/ready", timeout=10)
    assert r.status_code == 200, r.text
    return r.json()


def test_unchanged_folder_is_served_first_and_reported_current(make_settings, cad_db, tmp_path, helpers):
    running_server, wait_until = helpers.running_server, helpers.wait_until
    # a folder of other content than the warm cache's (a copy of the same content would load
    # that version, whose manifest names the original folder: then every start reads the catalog)
    root, _ = _catalog(cad_db, tmp_path, drop=1)
    with running_server(make_settings(cad_root=root)) as base:  # builds
        first = _ready(base)
    with running_server(make_settings(cad_root=root)) as base:
        info = _ready(base)
        assert info["index_version"] == first["index_version"]
        assert info["catalog"] in ("checking", "current")
        assert wait_until(lambda: _ready(base)["catalog"] == "current", 60, "the catalog check")
        assert _ready(base)["index_version"] == first["index_version"]  # nothing rebuilt
        jobs = httpx.get(base + "/metrics", timeout=10).text
        assert 'cadret_rebuild_jobs_total{status="succeeded"} 1.0' not in jobs


def test_changed_folder_answers_from_the_stored_index_then_swaps_in_the_rebuilt_one(
        make_settings, cad_db, cache_dir, tmp_path, helpers):
    running_server, wait_until = helpers.running_server, helpers.wait_until
    root, dropped = _catalog(cad_db, tmp_path, drop=2)
    with running_server(make_settings(cad_root=root)) as base:
        old = _ready(base)
    assert old["count"] == 46
    for kept, folder in dropped:  # two models added while the service was down
        shutil.copytree(kept, folder)

    with running_server(make_settings(cad_root=root)) as base:
        info = _ready(base)
        # ready at once on the version of this folder that the store holds
        assert info["index_version"] == old["index_version"] and info["count"] == 46
        new = wait_until(lambda: (r := _ready(base))["count"] == 48 and r["catalog"] == "current" and r,
                         120, "the rebuilt index")
        assert new["index_version"] != old["index_version"]
        assert (cache_dir / "index" / "CURRENT").read_text().strip() == new["index_version"]
        for kept, _ in dropped:  # the added models are served
            assert httpx.get(f"{base}/cads/{kept.parent.name}/{kept.name}", timeout=10).status_code == 200

    # the next start loads the rebuilt version and finds it current
    with running_server(make_settings(cad_root=root)) as base:
        assert _ready(base)["index_version"] == new["index_version"]
        assert wait_until(lambda: _ready(base)["catalog"] == "current", 60, "the catalog check")


def test_startup_check_is_ready_only_with_the_current_index(make_settings, cad_db, tmp_path, helpers):
    running_server = helpers.running_server
    root, dropped = _catalog(cad_db, tmp_path, drop=1)
    with running_server(make_settings(cad_root=root)) as base:
        old = _ready(base)
    for kept, folder in dropped:
        shutil.copytree(kept, folder)
    with running_server(make_settings(cad_root=root, catalog_check="startup")) as base:
        info = _ready(base)
        assert info["count"] == old["count"] + 1 and info["catalog"] == "checked"
        assert info["index_version"] != old["index_version"]


def test_catalog_check_setting_is_validated():
    import pytest
    from pydantic import ValidationError

    from service.settings import Settings

    with pytest.raises(ValidationError, match="catalog_check"):
        Settings(catalog_check="sometimes")
