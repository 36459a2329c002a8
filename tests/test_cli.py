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


def test_verb_table_matches_what_each_module_registers():
    """VERB_MODULES (which module a command line naming a verb imports) agrees with the verbs
    every module registers, so no verb is routed to a module that lacks it."""
    from cadret.cli import VERB_MODULES

    assert set(VERB_MODULES.values()) == set(COMMAND_MODULES)
    for name in COMMAND_MODULES:
        import argparse

        sub = argparse.ArgumentParser().add_subparsers(dest="command")
        importlib.import_module(name).register(sub)
        assert set(sub.choices) == {v for v, m in VERB_MODULES.items() if m == name}, name
    for verb in VERB_MODULES:  # the parser built for a verb parses it
        choices = build_parser(verb)._subparsers._group_actions[0].choices
        assert verb in choices


def test_a_named_verb_imports_only_its_module():
    import subprocess
    import sys

    code = ("import sys; from cadret.cli import build_parser; build_parser('serve'); "
            "print(sorted(m for m in ('numpy', 'geometry', 'synth', 'model', 'evaluation', 'index') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    code = "import sys; from cadret.cli import build_parser; build_parser(None); print('geometry' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "True"  # the full parser (cadret --help, an unknown verb) registers every module
