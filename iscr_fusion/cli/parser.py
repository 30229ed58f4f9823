"""The ``iscr-fusion`` argument parser (``datasets/README.md`` section 5)."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

from .._version import __version__
from .commands import COMMANDS


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand of :data:`~iscr_fusion.cli.commands.COMMANDS`."""
    parser = Parser(prog="iscr-fusion",
                    description="State estimation for continuum robots with string potentiometers: "
                                "simulate recordings, track (EKF) and smooth (factor graph) them, "
                                "analyse sensor designs, evaluate estimates.")
    parser.add_argument("--version", action="version", version=f"iscr-fusion {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for command in COMMANDS:
        command.register(sub)
    return parser
