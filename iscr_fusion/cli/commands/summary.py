"""``iscr-fusion summary``: the chain, state layout and sensors of a robot description."""

from __future__ import annotations

import argparse
from typing import Any

from .. import arguments


def register(sub: Any) -> None:
    p = sub.add_parser("summary", help="print the chain, state layout and sensors of a robot description")
    arguments.robot(p, required=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...kinematics.robot import Robot
    print(Robot.from_yaml(arguments.robot_path(args.robot)).summary())
    return 0
