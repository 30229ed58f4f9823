"""``iscr-fusion analyze``: observability of the string/tendon design."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import arguments
from ..options import count, positive, seed

MAX_SAMPLES = 2000
"""Largest ``--samples``."""


def register(sub: Any) -> None:
    p = sub.add_parser("analyze", help="observability of the string/tendon design: singular values, rank, "
                                       "unobservable modes, tip standard deviation",
                       description="Per segment: singular values of the noise-whitened reading Jacobian, its "
                                   "rank and condition number, the modes unobservable without a prior, and the "
                                   "posterior tip-position standard deviation [mm] from strings alone, from all "
                                   "sensors, and with the prior, at the straight shape and over bent shapes.")
    arguments.robot(p, required=False)
    p.add_argument("--samples", type=count(0, MAX_SAMPLES), default=20,
                   help=f"number of random bent shapes, 0 to {MAX_SAMPLES} (default 20)")
    p.add_argument("--bend-deg", type=positive(float, 360.0), default=60.0,
                   help="typical bend of the sampled shapes [deg] (default 60)")
    p.add_argument("--seed", type=seed, default=0)
    p.set_defaults(func=run)


@dataclass(frozen=True)
class AnalyzeOptions:
    """``analyze``: the robot description, the number of random bent shapes, their typical bend
    [deg] and the seed."""

    robot: Path
    samples: int
    bend_deg: float
    seed: int

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> AnalyzeOptions:
        """From the parsed arguments (``--robot`` defaults to the shipped robot)."""
        return cls(arguments.robot_path(args.robot), int(args.samples), float(args.bend_deg), int(args.seed))


def run(args: argparse.Namespace) -> int:
    opts = AnalyzeOptions.from_args(args)
    from ...evaluation.observability import analyze_robot
    from ...kinematics.robot import Robot
    from ..preflight import file_input, preflight
    preflight([file_input(opts.robot, "robot description")], [])
    robot = Robot.from_yaml(opts.robot)
    print(analyze_robot(robot, samples=opts.samples, seed=opts.seed, bend_deg=opts.bend_deg).format())
    return 0
