"""``iscr-fusion analyze``: observability of the string/tendon design."""

from __future__ import annotations

import argparse
from typing import Any

from .. import arguments


def register(sub: Any) -> None:
    p = sub.add_parser("analyze", help="observability of the string/tendon design: singular values, rank, "
                                       "unobservable modes, tip standard deviation",
                       description="Per segment: singular values of the noise-whitened reading Jacobian, its "
                                   "rank and condition number, the modes unobservable without a prior, and the "
                                   "posterior tip-position standard deviation [mm] from strings alone, from all "
                                   "sensors, and with the prior, at the straight shape and over bent shapes.")
    arguments.robot(p, required=False)
    p.add_argument("--samples", type=int, default=20, help="number of random bent shapes (default 20)")
    p.add_argument("--bend-deg", type=float, default=60.0, help="typical bend of the sampled shapes [deg]")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...evaluation.observability import analyze_robot
    from ...kinematics.robot import Robot
    robot = Robot.from_yaml(arguments.robot_path(args.robot))
    print(analyze_robot(robot, samples=args.samples, seed=args.seed, bend_deg=args.bend_deg).format())
    return 0
