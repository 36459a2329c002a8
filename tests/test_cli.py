"""The `cadret` entry point: every package's verbs are registered, in one parser."""

from __future__ import annotations

import importlib

import pytest

from cadret.cli import COMMAND_MODULES, build_parser, main

VERBS = ("voxelize", "synth", "proxy", "train", "evaluate", "evaluate-real", "index", "serve", "retrieve")


def test_every_command_module_exists_and_registers():
    for name in COMMAND_MODULES:  # a missing module would silently drop its verbs
        assert callable(importlib.import_module(name).register), name
    choices = build_parser()._subparsers._group_actions[0].choices
    assert set(VERBS) <= set(choices), sorted(set(VERBS) - set(choices))


def test_help_lists_the_verbs(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for verb in VERBS:
        assert verb in out


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out
