"""The ``iscr-fusion`` command line (``datasets/README.md`` section 5).

Exit status 0 on success and 2 on bad input, with one error line on stderr and no traceback;
130 on Ctrl-C and 143 on SIGTERM (nothing of the run's outputs is then left behind); 141 when
stdout is a pipe that was closed (``| head``), quietly.  Nothing imports this package; it
imports every other one.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ..errors import IscrFusionError
from ..yamlio import cut
from .outputs import Terminated, committed_since, discard_open, install_signal_handlers
from .parser import build_parser

__all__ = ["build_parser", "main"]

EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143
EXIT_BROKEN_PIPE = 141


def _quiet_stdout() -> None:
    """After a broken pipe: send what is left of stdout to /dev/null (no second error at exit)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    install_signal_handlers()
    os.environ.setdefault("RUST_LOG", "off")  # rerun's own log lines: its failures become our one error line
    mark = committed_since()
    prog = "iscr-fusion"
    try:
        args = build_parser().parse_args(argv)
        prog = f"iscr-fusion {args.command}"
        return int(args.func(args) or 0)
    except IscrFusionError as exc:
        sys.stderr.write(f"{prog}: error: {_one_line(exc)}\n")
        return 2
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    except OSError as exc:  # the system refused (a full disk, a vanished folder): one line, never a traceback
        where = f"{exc.filename}: " if exc.filename else ""
        sys.stderr.write(f"{prog}: error: {where}{exc.strerror or exc}\n")
        return 2
    except MemoryError:
        sys.stderr.write(f"{prog}: error: out of memory (the input is too large for this machine)\n")
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM (Terminated)
        return _interrupted(prog, mark, exc)
    except SystemError as exc:  # a signal inside a C callback (numba loading a cached kernel) arrives wrapped
        cause = exc.__cause__ or exc.__context__
        if isinstance(cause, KeyboardInterrupt):
            return _interrupted(prog, mark, cause)
        raise
    finally:
        discard_open()


def _interrupted(prog: str, mark: list[Path], exc: KeyboardInterrupt) -> int:
    """The one line and exit status of a run stopped by Ctrl-C or SIGTERM."""
    done = committed_since(mark)
    kept = f"; the outputs were complete and are kept ({', '.join(map(str, done))})" if done else \
        "; nothing written"
    sys.stderr.write(f"{prog}: {'terminated' if isinstance(exc, Terminated) else 'interrupted'}{kept}\n")
    return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED


MAX_ERROR_LINE = 2000
"""Longest error line [characters]: a message that would be longer (a value quoted whole) is cut."""


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc)[: 2 * MAX_ERROR_LINE].split("\n"))
    return cut(text, MAX_ERROR_LINE) if text else type(exc).__name__
