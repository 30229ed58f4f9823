"""``iscr-fusion ros-play``: publish a recording's sensor messages onto the ROS 2 graph (section 8)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ...conventions import DEFAULT_TOPICS
from ...errors import BagError
from ..options import count, positive, within

MAX_RATE = 1e6
"""Largest ``--rate`` (a multiple of real time; 0 is as fast as possible)."""


def register(sub: Any) -> None:
    p = sub.add_parser("ros-play", help="publish a recording's strings and joints messages on ROS 2, in stamp order",
                       description="Publishes the strings and joints messages of BAG (sensor_msgs/JointState, "
                                   "header.stamp = the recorded stamp) in stamp order, for iscr-fusion ros, tests, "
                                   "demos and labs without the robot. Waits for a subscriber on each topic first "
                                   "and for every acknowledgement at the end (reliable QoS).")
    p.add_argument("bag", type=Path, metavar="BAG", help="ROS 1 .bag or ROS 2 folder (sqlite3 or mcap)")
    p.add_argument("--rate", type=within(0.0, MAX_RATE), default=1.0, metavar="X",
                   help="speed as a multiple of the recording's (default 1: real time; 0: as fast as possible)")
    p.add_argument("--robot", type=Path, default=None, metavar="ROBOT.yaml",
                   help="take the sensor topics from this description (default /iscr/strings and /joint_states)")
    p.add_argument("--wait", type=positive(float, 3600.0), default=10.0, metavar="S",
                   help="wait up to S seconds for a subscriber on each topic (default 10)")
    p.add_argument("--qos-reliability", choices=["reliable", "best_effort"], default="reliable",
                   help="publishers' reliability (default reliable)")
    p.add_argument("--qos-depth", type=count(0, 1 << 20), default=0, metavar="N",
                   help="publishers' history depth (0: keep all)")
    p.add_argument("--ros-args", nargs=argparse.REMAINDER, default=None, metavar="ARG",
                   help="ROS arguments for rclpy (last)")
    p.set_defaults(func=run)


class _AllNames(set[str]):
    """Every reading name: ros-play republishes a message as recorded."""

    def __contains__(self, name: object) -> bool:
        return True


@dataclass(frozen=True)
class RosPlayOptions:
    """``ros-play``: the recording, the speed (a multiple of real time; 0: as fast as possible),
    the description whose topics are used (None: the default topics), the wait for subscribers
    [s], the publishers' QoS and the ROS arguments."""

    bag: Path
    rate: float
    robot: Path | None
    wait_s: float
    reliability: str
    depth: int
    ros_args: tuple[str, ...] | None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RosPlayOptions:
        """From the parsed arguments."""
        return cls(Path(args.bag), float(args.rate), args.robot, float(args.wait), str(args.qos_reliability),
                   int(args.qos_depth), None if args.ros_args is None else tuple(args.ros_args))


def run(args: argparse.Namespace) -> int:
    return play_command(RosPlayOptions.from_args(args))


def play_command(opts: RosPlayOptions) -> int:
    """Publish the recording (after the pre-flight of the bag and the description); the exit status."""
    from ..preflight import bag_input, file_input, preflight
    preflight([bag_input(opts.bag), file_input(opts.robot, "robot description")], [])
    from ...io.reader import BagQuery, read_recording
    from ...kinematics.robot import Robot
    from ...ros.play import play
    from ...ros.runtime import require_rclpy
    topics = Robot.from_yaml(opts.robot).topics if opts.robot is not None else dict(DEFAULT_TOPICS)
    require_rclpy()
    rec = read_recording(opts.bag, BagQuery(_AllNames(), topics["strings"], topics["joints"]))
    if not rec.measurements:
        raise BagError(f"{opts.bag}: no messages on {topics['strings']} or {topics['joints']}")
    res = play(rec.measurements, topics, rate=opts.rate, wait_s=opts.wait_s, reliability=opts.reliability,
               depth=opts.depth, ros_args=None if opts.ros_args is None else list(opts.ros_args))
    counts = ", ".join(f"{n} {k}" for k, n in res.counts.items())
    print(f"published {sum(res.counts.values())} messages ({counts}) in {res.elapsed_s:.2f} s"
          + ("" if res.acknowledged else "; not every subscriber acknowledged them"), flush=True)
    return 0
