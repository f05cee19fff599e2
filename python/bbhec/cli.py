"""The ``bbhec`` command line (argparse).

Subcommands live in ``bbhec/commands/<name>.py`` (``add_parser(subparsers)``, ``run(args)``).
Exit codes: 0 solved / ok, 2 usage, 3 bad input, 4 not solved to tolerance (status other than
"optimal"), 1 internal error, 130 interrupted.  Errors are one line on stderr
(``bbhec: error: ...``); ``-v`` adds the traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from typing import Optional, Sequence

from ._version import __version__
from .errors import InputError, UsageError

__all__ = ["main", "build_parser", "add_verbosity", "EXIT_OK", "EXIT_USAGE", "EXIT_INPUT",
           "EXIT_NOT_SOLVED", "EXIT_INTERNAL"]

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2
EXIT_INPUT = 3
EXIT_NOT_SOLVED = 4
EXIT_INTERRUPTED = 130

#: Subcommands in help order; bench and match are optional (other packages' modules).
COMMANDS = ("solve", "synth", "inspect", "evaluate", "crossval", "compare", "board_import",
            "export", "report", "bench", "match", "import_")
OPTIONAL_COMMANDS = ("bench", "match")


def add_verbosity(parser: argparse.ArgumentParser) -> None:
    """Add ``-q``/``-v`` to a subcommand (they may also be given before the subcommand)."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="print nothing but errors (no progress, no summary)")
    g.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                   help="more detail; tracebacks on errors")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line + usage, exit code 2
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"bbhec: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The full parser, with every available subcommand."""
    parser = _Parser(
        prog="bbhec",
        description="Globally optimal L-infinity hand-eye calibration with a certified lower "
                    "bound (branch-and-bound over rotations).",
        epilog="exit codes: 0 solved/ok, 2 usage, 3 bad input, 4 not solved to tolerance",
    )
    parser.add_argument("--version", action="version", version=f"bbhec {__version__}")
    g = parser.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", default=False, help=argparse.SUPPRESS)
    g.add_argument("-v", "--verbose", action="store_true", default=False, help=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f".commands.{name}", __package__)
        except ImportError as exc:
            if name not in OPTIONAL_COMMANDS:
                raise
            missing = getattr(exc, "name", None)
            if missing == f"{__package__}.commands.{name}":
                continue  # not part of this installation
            p = sub.add_parser(name, help=f"(unavailable: {exc})", add_help=False)
            p.set_defaults(_run=_unavailable(name, str(exc)))
            continue
        before = set(sub.choices)
        mod.add_parser(sub)
        for new in set(sub.choices) - before:
            sub.choices[new].set_defaults(_run=mod.run)
    parser.set_defaults(_subparsers=sub.choices)
    return parser


def _unavailable(name: str, why: str):
    def run(args) -> int:
        raise UsageError(f"'bbhec {name}' is unavailable in this installation: {why}")

    return run


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the CLI; returns the exit code (the ``bbhec`` script exits with it)."""
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(None if argv is None else list(argv))
        if extra:
            # Reported by the subcommand's own parser, so the usage line printed is that of
            # the command the user typed (argparse would print the top-level one).
            sub = getattr(args, "_subparsers", {}).get(getattr(args, "command", None), parser)
            sub.error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # --help, --version, usage errors
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    verbose = bool(getattr(args, "verbose", False))
    if getattr(args, "command", None) is None or not hasattr(args, "_run"):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(args._run(args))
    except UsageError as exc:
        return _fail(exc, EXIT_USAGE, verbose)
    except InputError as exc:
        return _fail(exc, EXIT_INPUT, verbose)
    except KeyboardInterrupt:
        print("bbhec: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except Exception as exc:  # anything else is a bug or an environment problem
        if verbose:
            traceback.print_exc()
        msg = f"{type(exc).__name__}: {exc}" if not isinstance(exc, ImportError) else str(exc)
        print(f"bbhec: error: {msg}" + ("" if verbose else " (run with -v for the traceback)"),
              file=sys.stderr)
        return EXIT_INTERNAL


def _fail(exc: BaseException, code: int, verbose: bool) -> int:
    if verbose:
        traceback.print_exc()
    msg = " ".join(str(exc).split("\n"))
    print(f"bbhec: error: {msg}", file=sys.stderr)
    return code
