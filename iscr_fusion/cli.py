"""The ``iscr-fusion`` command line (conventions section 5).

Exit status 0 on success and 2 on bad input, with one error line on stderr and no traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, NoReturn

from .errors import IscrFusionError

DEFAULT_ROBOT = Path(__file__).resolve().parents[1] / "datasets" / "robots" / "iscr.yaml"


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(2)


def _robot_arg(p: argparse.ArgumentParser, required: bool = True) -> None:
    p.add_argument("--robot", required=required, type=Path, metavar="ROBOT.yaml",
                   help="robot description (conventions section 2)")


def _cmd_summary(args: argparse.Namespace) -> int:
    from .robot import Robot
    print(Robot.from_yaml(args.robot).summary())
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from .analysis import analyze_robot
    from .robot import Robot
    robot = Robot.from_yaml(args.robot)
    print(analyze_robot(robot, samples=args.samples, seed=args.seed, bend_deg=args.bend_deg).format())
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = _Parser(prog="iscr-fusion",
                     description="State estimation for continuum robots with string potentiometers: "
                                 "simulate recordings, track (EKF) and smooth (factor graph) them, "
                                 "analyse sensor designs, evaluate estimates.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("summary", help="print the chain, state layout and sensors of a robot description")
    _robot_arg(p)
    p.set_defaults(func=_cmd_summary)

    p = sub.add_parser("analyze", help="observability of the string/tendon design: singular values, rank, "
                                      "unobservable modes, tip standard deviation",
                       description="Per segment: singular values of the noise-whitened reading Jacobian, its "
                                   "rank and condition number, the modes unobservable without a prior, and the "
                                   "posterior tip-position standard deviation [mm] from strings alone, from all "
                                   "sensors, and with the prior, at the straight shape and over bent shapes.")
    _robot_arg(p)
    p.add_argument("--samples", type=int, default=20, help="number of random bent shapes (default 20)")
    p.add_argument("--bend-deg", type=float, default=60.0, help="typical bend of the sampled shapes [deg]")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_cmd_analyze)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return parser


_EXTRA_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except IscrFusionError as exc:
        sys.stderr.write(f"iscr-fusion {args.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"iscr-fusion {args.command}: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
