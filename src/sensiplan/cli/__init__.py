"""The `sensiplan` command line. Each sub-command lives in its own module with a
`register(subparsers)` function that adds its parser and sets `func(args) -> int`."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# Sub-command modules, in the order `sensiplan --help` lists them.
_COMMAND_MODULES = (
    "plan",
    "benchmark",
    "optimise",
    "tubes",
    "simulate",
    "dataset",
    "train",
    "evaluate_model",
)


class CliError(Exception):
    """A user-facing error: printed as one line, exit code 2, no traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sensiplan",
        description="Robust quadrotor motion planning with closed-loop sensitivity tubes.",
    )
    from sensiplan import __version__

    parser.add_argument("--version", action="version", version=f"sensiplan {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(f"sensiplan.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"sensiplan.cli.{name}":
                continue  # that command is not part of this build
            raise
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    # One pinned XLA thread makes rollouts ~1.6x faster (see _jax_setup). Not for the
    # multi-process dataset generator or training, nor inside a test runner whose workers
    # share the cores.
    if args.command not in ("dataset", "train") and "PYTEST_CURRENT_TEST" not in os.environ:
        from sensiplan._jax_setup import run_xla_on_one_core

        run_xla_on_one_core()
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f"sensiplan {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sensiplan {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
