"""The argument parser of ``thor``: the top-level parser; each command module adds its own
subparser (``register``), with the types and option groups of :mod:`thor.cli.options`."""

from __future__ import annotations

import argparse

from thor import __version__
from thor.cli import demo, describe, evaluate, library, recognize, scenes, segment, serve

__all__ = ["COMMAND_MODULES", "build_parser"]

#: The modules whose ``register(sub)`` add the subcommands, in the order ``thor --help`` lists them.
COMMAND_MODULES = (demo, library, recognize, segment, serve, evaluate, scenes, describe)


def build_parser() -> argparse.ArgumentParser:
    """The ``thor`` parser; a parsed command's ``handler(args)`` runs it and returns the exit code."""
    ap = argparse.ArgumentParser(
        prog="thor",
        description="THOR: topological (TOPS) recognition of occluded objects in cluttered RGB-D frames.",
        epilog="Exit codes: 0 ok, 1 failure (one line on stderr), 2 usage.  Units: metres, degrees, milliseconds.",
    )
    ap.add_argument("--version", action="version", version=f"thor {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in COMMAND_MODULES:
        module.register(sub)
    return ap
