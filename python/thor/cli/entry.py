"""``main``: parse, run the command, turn every failure into one line and an exit code."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from thor.cli.common import log
from thor.cli.parser import build_parser
from thor.errors import CommandError, ThorError, UsageError


def _fail(prog: str, message: str, code: int) -> NoReturn:
    sys.stderr.write(f"{prog}: error: {' '.join(message.split())}\n")
    raise SystemExit(code)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``thor`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)  # usage errors exit 2 here
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(name)s: %(message)s", stream=sys.stderr)

    def one_line_warning(message: Warning | str, category: type[Warning], *_: Any, **__: Any) -> str:
        return f"thor: warning: {message}\n"

    warnings.formatwarning = one_line_warning
    prog = f"thor {args.command}"
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        code = handler(args)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return code
    except BrokenPipeError:
        return _broken_pipe()
    except UsageError as exc:
        args.command_parser.print_usage(sys.stderr)  # the command's usage, as argparse's own errors show
        _fail(prog, str(exc), 2)
    except (CommandError, ThorError) as exc:
        if args.verbose >= 2:
            log.exception("failed")
        _fail(prog, str(exc), 1)
    except OSError as exc:
        if args.verbose >= 2:
            log.exception("failed")
        where = f": {exc.filename}" if exc.filename else ""
        _fail(prog, f"{exc.strerror or exc}{where}", 1)
    except KeyboardInterrupt:
        _fail(prog, "interrupted", 130)
    except Exception as exc:  # a bug or an input no check caught: still one line, the traceback on -vv
        if args.verbose >= 2:
            log.exception("failed")
        _fail(prog, f"unexpected {type(exc).__name__}: {str(exc)[:300]} (rerun with -vv for the traceback)", 1)


def _broken_pipe() -> NoReturn:
    """The reader of stdout went away (``thor inspect LIB | head -1``): stop quietly.

    The Python documentation's recipe (signal module, "Note on SIGPIPE"): point stdout at
    /dev/null so the interpreter's final flush cannot fail again, and exit with 141 =
    128 + SIGPIPE, what a shell reports for a tool killed by SIGPIPE (``yes | head -1``).
    141 rather than 0: the output *was* cut short, and ``set -o pipefail`` scripts should
    see that the same way as for any other Unix tool; no message, since the reader chose to stop.
    """
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    raise SystemExit(141)
