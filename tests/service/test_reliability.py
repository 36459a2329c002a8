"""Reliability against killed processes, slow clients and shutdowns (issue #21): what the
service cleans at startup, its read deadlines and its bounded, draining shutdown."""

from __future__ import annotations

import os
import shutil
import time


def test_startup_removes_what_killed_writers_left_in_the_store(make_client, make_settings):
    from index.store import IndexStore

    store = IndexStore(make_settings().index_dir)
    live = store.current_version()
    tmp = store.versions_dir / f".tmp-{live}"  # a save killed while writing its files
    shutil.copytree(store.versions_dir / live, tmp)
    orphan = "29990101T000000000000Z-orphan"  # a rebuild killed before it moved CURRENT
    shutil.copytree(store.versions_dir / live, store.versions_dir / orphan)
    later = time.time() + 5
    os.utime(store.versions_dir / orphan, (later, later))
    client = make_client()
    assert client.get("/index").json()["version"] == live
    assert store.list_versions() == [live]
    assert not list(store.versions_dir.glob(".tmp-*"))
