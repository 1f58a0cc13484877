"""Command-line interface: ``granshear <stage> ...``.

A thin layer: parse, call the library, write files.  Each pipeline stage lives
in its own module exposing ``register(subparsers)``; this file only gathers
them, so ``main(argv)`` can be called from tests.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from .errors import GranshearError

__all__ = ["main", "build_parser"]

# module path -> registers one or more subcommands
_STAGES = (
    "granshear.model.cli",
    "granshear.measure.cli",
    "granshear.fit_cli",
    "granshear.fit_model_cli",
    "granshear.dynamics_cli",
    "granshear.demo",
    "granshear.dem.cli",
)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="granshear",
        description="Dense granular shear flow: model, measurement, fit and report "
        "(Bocquet, Losert, Schalk, Lubensky & Gollub, PRE 65, 011307).",
    )
    parser.add_argument("--version", action="version", version=f"granshear {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _STAGES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # stage not built yet
                continue
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit code (0 ok, 2 bad input, 1 failure)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except GranshearError as exc:
        print(f"granshear {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
