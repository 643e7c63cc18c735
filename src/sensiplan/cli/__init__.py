"""The `sensiplan` command line. Each sub-command lives in its own module with a
`register(subparsers)` function that adds its parser and sets `func(args) -> int`.

Exit statuses (every command): 0 solved / done, 1 no solution (a planner or a leg found no
trajectory), 2 bad input (options, input files, an output that cannot be written or is in use by
another run, a write that fails; one line on stderr, no traceback), 130 interrupted (Ctrl-C; one
line on stderr), 143 terminated (SIGTERM, e.g. from ``timeout`` or a job scheduler; one line on
stderr). Interrupted or terminated, a run releases its output lock and removes the folders it
created if they are still empty.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from sensiplan.jax_config import configure_jax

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
    "view",
    "export",
)


EXIT_SOLVED, EXIT_NO_SOLUTION, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_TERMINATED = 143  # 128 + SIGTERM, as a shell reports a process that SIGTERM ended
EXIT_STATUS_HELP = (
    "exit status: 0 solved (or done), 1 no solution, 2 bad input (options, input files, an "
    "output that cannot be written or is in use by another run), 130 interrupted (Ctrl-C), "
    "143 terminated (SIGTERM)"
)


class Terminated(KeyboardInterrupt):
    """Raised in the main thread by SIGTERM during a command, so that it ends as a Ctrl-C does
    (its ``finally`` blocks run: the output lock is released) but with exit status 143."""


def _raise_terminated(signum: int, frame: Any) -> NoReturn:
    raise Terminated()


class CliError(Exception):
    """A user-facing error: printed as one line, exit code 2, no traceback."""


#: ``done()`` callbacks of progress lines drawn with "\r" and not ended by a newline yet;
#: ``main`` calls them before printing its own line (see ``open_progress_line``).
_open_lines: list[Callable[[], None]] = []


def open_progress_line(done: Callable[[], None]) -> None:
    """Register the ``done`` (end the line) callback of a progress line that is being drawn."""
    if done not in _open_lines:
        _open_lines.append(done)


def close_progress_line(done: Callable[[], None]) -> None:
    """Forget a progress line that has been ended."""
    if done in _open_lines:
        _open_lines.remove(done)


def _end_progress_lines() -> None:
    while _open_lines:
        _open_lines.pop()()


class OneLineErrorParser(argparse.ArgumentParser):
    """An ArgumentParser whose option errors are one line on stderr (no usage block), exit
    status 2: ``sensiplan plan: error: argument --mc-runs: '-1' must be at least 1 (see
    sensiplan plan --help)``. Sub-command parsers are of this class too (``add_subparsers``
    uses the parent's class); --help is unchanged."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(message.splitlines())
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {text} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="sensiplan",
        description="Robust quadrotor motion planning with closed-loop sensitivity tubes.",
        epilog=EXIT_STATUS_HELP[:1].upper() + EXIT_STATUS_HELP[1:] + ".",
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
    for sub in subparsers.choices.values():
        for action in sub._actions:
            if action.type is Path:
                action.type = _non_empty_path
    return parser


def _non_empty_path(text: str) -> Path:
    """argparse type of every path option: ``Path(text)``, refusing an empty text, which
    ``Path`` would read as the current folder (`plan --out ""` wrote its files there)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("the path is empty")
    return Path(text)


#: A token that starts with "-" and a digit (or ".digit"): a negative number or a comma list
_NEGATIVE_VALUE = re.compile(r"^-\.?\d[\d.eE+\-,]*$")
#: the negative numbers argparse itself reads as values (its _negative_number_matcher)
_ARGPARSE_NEGATIVE = re.compile(r"^-\d+$|^-\d*\.\d+$")


#: a number or a comma list of numbers, of either sign
_NUMBERS = re.compile(r"^[-+]?\.?\d[\d.eE+\-,]*$")
#: the options that take a list of numbers (comma or space separated: cli.common)
_NUMBER_LIST_OPTIONS = ("--gains", "--delta-p")


def _value_options(parser: argparse.ArgumentParser) -> set[str]:
    """The option strings of ``parser`` and its sub-commands that take a value (not flags)."""
    found: set[str] = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found |= _value_options(sub)
        elif action.option_strings and action.nargs != 0:
            found.update(action.option_strings)
    return found


def _attach_negative_values(argv: list[str], value_options: set[str] | None = None) -> list[str]:
    """``--option=VALUE`` for ``--option VALUE`` where VALUE is a negative number argparse
    would take for an option (``--delta-p -0.07,0.03,...`` or ``--time-limit -1e-3``: argparse
    only knows plain negative numbers such as -0.07); the numbers after a list option
    (``--delta-p -1e-3 0.03 ...``) are joined into one comma list. No sensiplan option looks
    like a number. value_options: the options that take a value (None: every option); a flag
    is left alone, so argparse names the stray number."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        token = argv[i]
        takes_value = value_options is None or token in value_options
        if token.startswith("--") and token != "--" and "=" not in token and takes_value:
            end = i + 1
            if token in _NUMBER_LIST_OPTIONS:
                while end < len(argv) and _NUMBERS.match(argv[end]):
                    end += 1
            else:
                end = min(i + 2, len(argv))
            values = argv[i + 1 : end]
            if values and any(
                _NEGATIVE_VALUE.match(v) and not _ARGPARSE_NEGATIVE.match(v) for v in values
            ):
                out.append(f"{token}={','.join(values)}")
                i = end
                continue
        out.append(token)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit status (see the module docstring)."""
    from sensiplan.cli import outputs

    command = "sensiplan"
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _unraisable_hook(previous_hook)
    interrupted = False
    exit_status = EXIT_INTERRUPTED
    previous_sigint: Any = None
    previous_sigterm = _set_signal(signal.SIGTERM, _raise_terminated)
    try:
        configure_jax()  # float64, XLA flags, compilation cache: before any JAX computation
        parser = build_parser()
        args, unknown = parser.parse_known_args(
            _attach_negative_values(sys.argv[1:] if argv is None else list(argv),
                                    _value_options(parser))
        )
        if unknown:  # named by the sub-command, so the hint points at its --help
            _command_parser(parser, getattr(args, "command", None)).error(
                f"unrecognized arguments: {' '.join(unknown)}"
            )
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_BAD_INPUT
        command = f"sensiplan {args.command}"
        outputs.current_command = command
        # One pinned XLA thread makes rollouts ~1.6x faster (see jax_config). Not for the
        # multi-process dataset generator or training, nor inside a test runner whose workers
        # share the cores.
        if args.command not in ("dataset", "train") and "PYTEST_CURRENT_TEST" not in os.environ:
            from sensiplan.jax_config import run_xla_on_one_core

            run_xla_on_one_core()
        return int(args.func(args) or 0)
    except CliError as exc:
        _end_progress_lines()
        print(f"{command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # e.g. a disk that fills up while the outputs are written
        _end_progress_lines()
        where = f"{_output_name(exc.filename)}: " if exc.filename else ""
        print(f"{command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as exc:
        interrupted = True
        # A second Ctrl-C (or SIGTERM) must not turn the clean-up below into a traceback.
        previous_sigint = _set_sigint(signal.SIG_IGN)
        _set_signal(signal.SIGTERM, signal.SIG_IGN)
        terminated = isinstance(exc, Terminated)
        exit_status = EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
        had_line = bool(_open_lines)
        _end_progress_lines()
        # On a terminal, write over the "^C" it echoed (unless a progress line was ended).
        start = "\r" if not had_line and not terminated and sys.stderr.isatty() else ""
        what = "terminated (SIGTERM)" if terminated else "interrupted"
        print(f"{start}{command}: {what}", file=sys.stderr)
        return exit_status
    finally:
        outputs.release_locks()
        _open_lines.clear()
        if interrupted and argv is None:
            # The command line, interrupted: end the process now. Finalising the interpreter
            # while JAX's threads may still compile can crash (seen once: SIGSEGV after the
            # message), which would replace exit status 130.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(exit_status)
        sys.unraisablehook = previous_hook
        _set_signal(signal.SIGTERM, previous_sigterm)
        if interrupted:
            _set_sigint(previous_sigint)


def _output_name(filename: Any) -> Any:
    """The file a message should name: the output itself for the temp file that
    ``sensiplan.atomic.atomic_open`` writes beside it (``.NAME.XXXXXXXX.tmp``), which the user
    never asked for; any other name unchanged."""
    name = os.path.basename(os.fspath(filename)) if isinstance(filename, str | os.PathLike) else ""
    match = re.fullmatch(r"\.(.+)\.[A-Za-z0-9_]{8}\.tmp", name)
    if match is None:
        return filename
    return os.path.join(os.path.dirname(os.fspath(filename)), match.group(1))


def _command_parser(parser: argparse.ArgumentParser,
                    command: str | None) -> argparse.ArgumentParser:
    """The parser of sub-command ``command`` (``parser`` itself when there is none)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            return action.choices[command]
    return parser


def _set_sigint(handler: Any) -> Any:
    """Set the SIGINT handler (main thread only; elsewhere a no-op); returns the previous."""
    return _set_signal(signal.SIGINT, handler)


def _set_signal(signum: int, handler: Any) -> Any:
    """Set a signal's handler (main thread only; elsewhere a no-op); returns the previous."""
    import threading

    previous = signal.getsignal(signum)
    if threading.current_thread() is threading.main_thread() and handler is not None:
        signal.signal(signum, handler)
    return previous


def _unraisable_hook(default: Callable[[Any], None]) -> Callable[[Any], None]:
    """An ``unraisablehook`` for a command's run: a Ctrl-C that landed in a finaliser or a
    garbage-collector callback (where Python only reports it) is raised again in the main
    thread 50 ms later (a SIGINT sent by a timer thread, so not inside this hook), so that it
    stops the run."""
    import threading

    main_thread = threading.main_thread().ident

    def hook(unraisable: Any) -> None:
        if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
            # send again the signal that was swallowed (a SIGTERM stays a SIGTERM: status 143)
            terminated = issubclass(unraisable.exc_type, Terminated)
            signum = signal.SIGTERM if terminated else signal.SIGINT
            timer = threading.Timer(0.05, signal.pthread_kill, (main_thread, signum))
            timer.daemon = True
            timer.start()
            return
        default(unraisable)

    return hook


if __name__ == "__main__":
    sys.exit(main())
