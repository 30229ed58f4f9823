"""``iscr-fusion ros-play``: publish a recording's sensor messages onto the ROS 2 graph (section 8)."""

from __future__ import annotations

import argparse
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


def run(args: argparse.Namespace) -> int:
    from ...io.reader import BagQuery, read_recording
    from ...kinematics.robot import Robot
    from ...ros.play import play
    from ...ros.runtime import require_rclpy
    topics = Robot.from_yaml(args.robot).topics if args.robot is not None else dict(DEFAULT_TOPICS)
    require_rclpy()
    rec = read_recording(args.bag, BagQuery(_AllNames(), topics["strings"], topics["joints"]))
    if not rec.measurements:
        raise BagError(f"{args.bag}: no messages on {topics['strings']} or {topics['joints']}")
    res = play(rec.measurements, topics, rate=args.rate, wait_s=args.wait, reliability=args.qos_reliability,
               depth=args.qos_depth, ros_args=args.ros_args)
    counts = ", ".join(f"{n} {k}" for k, n in res.counts.items())
    print(f"published {sum(res.counts.values())} messages ({counts}) in {res.elapsed_s:.2f} s"
          + ("" if res.acknowledged else "; not every subscriber acknowledged them"), flush=True)
    return 0
