"""The `cadret` command line: one entry point, one sub-command per verb.

Each verb lives in the package it belongs to, in a module that exposes
``register(subparsers)``; the module must stay light to import (heavy libraries are
imported inside the command's function), so that `cadret --help` is instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# verb modules, in the order `cadret --help` lists them
COMMAND_MODULES: tuple[str, ...] = (
    "geometry.commands",   # cadret voxelize
    "synth.commands",      # cadret synth cads | scans | preview
    "model.commands",      # cadret proxy | train
    "evaluation.commands", # cadret evaluate
    "index.commands",      # cadret index build
    "service.commands",    # cadret serve | retrieve
)


def build_parser() -> argparse.ArgumentParser:
    """Returns the argument parser with every registered sub-command."""
    parser = argparse.ArgumentParser(
        prog="cadret",
        description="CAD retrieval for 3D scans: data, training, evaluation, index and service.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:  # a missing dependency of the module is a real error
                raise
            continue  # verb not installed in this build
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs the command line; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        result = args.func(args)
    except (ValueError, FileNotFoundError, FileExistsError, PermissionError) as exc:
        print(f"cadret {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
