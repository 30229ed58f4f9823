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
    from ..preflight import file_input, preflight
    path = arguments.robot_path(args.robot)
    preflight([file_input(path, "robot description")], [])
    print(Robot.from_yaml(path).summary())
    return 0
