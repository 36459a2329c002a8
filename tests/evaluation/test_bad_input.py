"""`cadret evaluate` refuses bad input with a clear error before any work."""

from __future__ import annotations

import shutil

import pytest

from cadret.cli import main


def _run(capsys, *argv):
    code = main(["evaluate", *map(str, argv)])
    return code, capsys.readouterr().err


def _checkpoint(path, resolution):
    """A real (untrained) checkpoint of the fast encoder at another grid size."""
    import torch

    from model.checkpoint import save_checkpoint
    from model.encoder import Encoder, EncoderConfig

    torch.manual_seed(0)
    save_checkpoint(path, Encoder(EncoderConfig("fast", resolution=resolution)), {"test": True})
    return path


def test_checkpoint_for_another_grid_size(tiny_benchmark, tmp_path, capsys):
    cads, scans = tiny_benchmark
    ckpt = _checkpoint(tmp_path / "ckpt16", 16)
    code, err = _run(capsys, "--checkpoint", ckpt, "--cads", cads, "--scans", scans,
                     "--json", tmp_path / "out.json", "--cache", tmp_path / "cache")
    assert code == 2
    assert "trained for 16^3 grids" in err and "32^3" in err
    assert not (tmp_path / "out.json").exists()
    assert not (tmp_path / "cache").exists()  # nothing voxelised, nothing trained


def test_cad_folder_missing_ground_truth_models(tiny_benchmark, tmp_path, capsys):
    cads, scans = tiny_benchmark
    partial = tmp_path / "cads"
    shutil.copytree(cads, partial)
    shutil.rmtree(partial / "03001627" / "box00")
    code, err = _run(capsys, "--cads", partial, "--scans", scans, "--methods", "random",
                     "--json", tmp_path / "out.json", "--cache", tmp_path / "cache")
    assert code == 2
    assert "misses 1 annotated ground-truth CAD" in err and "03001627/box00" in err
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--protocol", "unseen"], "does not match"),
        (["--boxes", "predicted"], "does not match"),
        (["--methods", "nonsense"], "unknown ['nonsense']"),
        (["--methods", "ours"], "needs `--checkpoint`"),
        (["--steps", "0"], "`--steps` must be >= 1"),
    ],
)
def test_other_bad_arguments(tiny_benchmark, tmp_path, capsys, extra, message):
    cads, scans = tiny_benchmark
    code, err = _run(capsys, "--cads", cads, "--scans", scans, "--json", tmp_path / "o.json",
                     "--cache", tmp_path / "cache", *extra)
    assert code == 2 and message in err
    assert not (tmp_path / "cache").exists()


def test_missing_scans_folder(tmp_path, capsys):
    code, err = _run(capsys, "--cads", tmp_path, "--scans", tmp_path / "nope", "--methods", "random",
                     "--json", tmp_path / "o.json")
    assert code == 2 and "is not a folder" in err


def test_update_replaces_only_the_methods_run_now(tiny_benchmark, tmp_path, capsys):
    """`--update` re-runs some methods into an earlier run's JSON: those rows are the new run's,
    the others stay as they were, and the update's command is listed."""
    import json

    cads, scans = tiny_benchmark
    out = tmp_path / "run.json"
    common = ["--cads", cads, "--scans", scans, "--cache", tmp_path / "cache", "--json", out]
    assert _run(capsys, *common, "--methods", "random,d2")[0] == 0
    fresh = json.loads(out.read_text())
    old = json.loads(out.read_text())
    for name in ("random", "d2"):  # stand-ins for rows an earlier code version wrote
        old["methods"][name]["metrics"]["top1"] = -1.0
    del old["methods"]["random"]["metrics"]["recall100"]  # a metric that code version lacked
    out.write_text(json.dumps(old))
    md = tmp_path / "run.md"
    assert _run(capsys, *common, "--methods", "d2", "--update", "--markdown", md)[0] == 0
    assert "| random |" in md.read_text()  # the older row is reported, its missing metric as "-"
    merged = json.loads(out.read_text())
    assert list(merged["methods"]) == ["random", "d2"]
    assert merged["methods"]["random"]["metrics"]["top1"] == -1.0
    assert merged["methods"]["d2"]["metrics"] == fresh["methods"]["d2"]["metrics"]
    assert merged["command"] == fresh["command"]
    assert [u["methods"] for u in merged["updates"]] == [["d2"]] and "--update" in merged["updates"][0]["command"]


@pytest.mark.parametrize("earlier, message", [
    (None, "does not exist"),
    ("not json", "is not JSON"),
    ({"num_queries": 1, "methods": {}, "same_inputs": True}, "num_queries (1 against 24)"),
    ({"scans": "/elsewhere", "methods": {}}, "differs in"),
])
def test_update_refuses_a_run_of_another_benchmark(tiny_benchmark, tmp_path, capsys, earlier, message):
    import json

    cads, scans = tiny_benchmark
    out = tmp_path / "run.json"
    if isinstance(earlier, dict) and earlier.pop("same_inputs", False):  # only the loaded benchmark differs
        earlier.update(scans=str(scans), cads=str(cads), checkpoint=None, seed=0)
    if earlier is not None:
        out.write_text(earlier if isinstance(earlier, str) else json.dumps(earlier))
    before = out.read_bytes() if out.exists() else None
    code, err = _run(capsys, "--cads", cads, "--scans", scans, "--cache", tmp_path / "cache", "--json", out,
                     "--methods", "random", "--update")
    assert code == 2 and message in err
    assert (out.read_bytes() if out.exists() else None) == before
    if message == "differs in":  # the scans differ
        assert "scans" in err and not (tmp_path / "cache").exists()  # refused before any work
