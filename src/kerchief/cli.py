"""The ``kerchief`` command: parse, validate, call one pipeline function, print.

Subcommands live in :mod:`kerchief.commands`, one module per group; each module has a
``register(subparsers)`` function and handlers that return a JSON-able dict (or a
:class:`~kerchief.commands.Result`). Errors become one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import json
import pkgutil
import signal
import sys
import threading
from collections.abc import Sequence
from typing import NoReturn

from kerchief import __version__
from kerchief.commands import Result
from kerchief.errors import KerchiefError
from kerchief.fileio.safe_io import escaped
from kerchief.jsonable import to_jsonable

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
_DISK_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


class OneLineErrorParser(argparse.ArgumentParser):
    """argparse whose errors are one line (bad input: one line on stderr, exit code 2);
    the usage stays one ``--help`` away. Subcommand parsers inherit the class."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="kerchief",
        description=(
            "Experiment data pipeline for handkerchief spinning with a tendon-driven wrist: "
            "record and read sessions, segment and measure the cloth, compare with the "
            "particle-spring simulator, watch it live in Rerun, export for learning."
        ),
        epilog="Run 'kerchief COMMAND --help' for the options of one command.",
    )
    parser.add_argument("--version", action="version", version=f"kerchief {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    import kerchief.commands as commands_pkg

    for info in sorted(pkgutil.iter_modules(commands_pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"kerchief.commands.{info.name}")
        module.register(sub)
    return parser


def emit(result: object, as_json: bool) -> None:
    if result is None:
        return
    if isinstance(result, Result):
        data, text = result.data, result.text
    else:
        data, text = result, None
    if as_json or text is None:
        print(json.dumps(to_jsonable(data), indent=None if as_json else 2))
    else:
        print(text)


def _one_line(exc: BaseException) -> str:
    """The error as one line: a message quoting a library's multi-line text is folded, and
    control characters (a file name carrying escape sequences) are printed escaped."""
    return escaped(" ".join(str(exc).split()))


def _disk_full(exc: OSError) -> str:
    """One line for a write the file system refused for want of space."""
    where = f" writing {exc.filename}" if exc.filename else ""
    return (
        f"no space left on the device{where} ({exc.strerror or 'ENOSPC'}); earlier outputs "
        "are kept and nothing half-written was left as complete: free space and rerun"
    )


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _stop_cleanly_on_sigterm() -> list:
    """SIGTERM (``kill``, a service manager) stops a command as Ctrl-C does: its cleanup runs
    (viewer processes stopped, temp files removed, a live recording finished). Returns the
    handler it replaced, in a list (empty off the main thread, where none can be set)."""
    if threading.current_thread() is not threading.main_thread():
        return []
    return [signal.signal(signal.SIGTERM, _interrupt)]


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help / --version (0) or a bad command line (2)
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    previous = _stop_cleanly_on_sigterm()
    try:
        result = args.func(args)
    except KerchiefError as exc:
        print(f"kerchief: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError) as exc:
        print(f"kerchief: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        if exc.errno not in _DISK_FULL and "No space left on device" not in str(exc):
            raise
        print(f"kerchief: error: {escaped(_disk_full(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("kerchief: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        for handler in previous:
            signal.signal(signal.SIGTERM, handler if handler is not None else signal.SIG_DFL)
    emit(result, getattr(args, "json", False))
    return result.exit_code if isinstance(result, Result) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
