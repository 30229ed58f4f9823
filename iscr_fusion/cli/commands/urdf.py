"""``iscr-fusion urdf``: the robot as a URDF (``datasets/README.md`` section 8)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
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


@dataclass(frozen=True)
class UrdfOptions:
    """``urdf``: the robot description, the URDF file written, disk links per segment and ``--force``."""

    robot: Path
    out: Path
    disks: int
    force: bool

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> UrdfOptions:
        """From the parsed arguments (``--robot`` defaults to the shipped robot)."""
        return cls(arguments.robot_path(args.robot), Path(args.out), int(args.disks), bool(args.force))


def run(args: argparse.Namespace) -> int:
    return write(UrdfOptions.from_args(args))


def write(opts: UrdfOptions) -> int:
    """Write the URDF (after the pre-flight: the description readable, ``--out`` neither it nor an
    existing file without ``--force``, its folder writable); the exit status."""
    from ..outputs import writing
    from ..preflight import file_input, file_output, preflight
    outs = preflight([file_input(opts.robot, "robot description")], [file_output(opts.out, "--out")], opts.force)
    from ...io.tf import write_urdf
    from ...kinematics.robot import Robot
    from ...kinematics.urdf import FrameTree
    robot = Robot.from_yaml(opts.robot)
    with outs, writing():
        write_urdf(robot, opts.robot, outs.staged(opts.out), opts.disks)
        outs.commit()
    frames = FrameTree(robot, opts.disks).frames
    floating = sum(f.kind == "floating" for f in frames)
    print(f"wrote {opts.out}: {len(frames)} links, {len(robot.joints)} revolute and {floating} floating joints")
    return 0
