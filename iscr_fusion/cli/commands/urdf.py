"""``iscr-fusion urdf``: the robot as a URDF (``datasets/README.md`` section 8)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ...conventions import DISKS_PER_SEGMENT
from .. import arguments
from ..options import positive

MAX_DISKS = 1000
"""Largest ``--disks`` per segment (as ``--points-per-segment``)."""


def register(sub: Any) -> None:
    p = sub.add_parser("urdf", help="write the robot as a URDF (floating disk joints, visual and collision geometry)",
                       description="Writes the URDF of a robot description: the base, each revolute joint as a "
                                   "<revolute> joint, each continuum segment as a chain of disk links on <floating> "
                                   "joints (their transforms come from /tf), <visual> and <collision> geometry, the "
                                   "tip. Link names are the TF frame names of iscr-fusion ros and of estimate bags.")
    arguments.robot(p, required=False)
    p.add_argument("--out", type=Path, required=True, metavar="ROBOT.urdf", help="output file (written atomically)")
    p.add_argument("--disks", type=positive(int, MAX_DISKS), default=DISKS_PER_SEGMENT, metavar="N",
                   help=f"disk links per segment (>= 2; default {DISKS_PER_SEGMENT}, the frames /tf carries)")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...io.tf import write_urdf
    from ...kinematics.urdf import FrameTree
    path = arguments.robot_path(args.robot)
    from ...kinematics.robot import Robot
    robot = Robot.from_yaml(path)
    write_urdf(robot, path, args.out, int(args.disks), args.force)
    frames = FrameTree(robot, int(args.disks)).frames
    floating = sum(f.kind == "floating" for f in frames)
    print(f"wrote {args.out}: {len(frames)} links, {len(robot.joints)} revolute and {floating} floating joints")
    return 0
