"""``iscr-fusion ros``: the live ROS 2 node (``datasets/README.md`` section 8).

rclpy is imported only here, inside :func:`run`: without ROS 2 the command fails with one line and
exit status 2, and the rest of iscr-fusion works as before.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...conventions import (
    DEFAULT_GATE,
    DISKS_PER_SEGMENT,
    MARKER_RATE,
    MOTIONS,
    OUTPUT_DEPTH,
    POINTS_PER_SEGMENT,
    REORDER_S,
)
from ..options import OutputOptions, bounded

if TYPE_CHECKING:
    from ...estimation.tracker import TrackEstimate


def register(sub: Any) -> None:
    p = sub.add_parser(
        "ros", help="live ROS 2 node: EKF on the sensor topics; estimates, markers, TF, diagnostics, URDF",
        description="Runs the EKF of `track` as a ROS 2 node: subscribes to the description's strings and joints "
                    "topics (sensor_msgs/JointState), fuses them in header-stamp order and publishes "
                    "/iscr/estimate/{tip,backbone,state,markers}, /diagnostics, /robot_description and (with "
                    "tf2_msgs) /tf. Every flag is also a ROS parameter (--ros-args -p gate:=0.999). "
                    "Every number is bounded as its parameter is (iscr_fusion/ros/bounds.py); an unknown "
                    "parameter name is refused. Ctrl-C stops it cleanly.")
    p.add_argument("--robot", type=Path, default=None, metavar="ROBOT.yaml",
                   help="robot description (datasets/README.md section 2; or the ROS parameter robot)")
    p.add_argument("--motion", choices=list(MOTIONS), default="random_walk", help="process model (default random_walk)")
    p.add_argument("--tendon-bias", action="store_true", help="estimate a bias per tendon with bias_sigma")
    p.add_argument("--gate", type=bounded("gate"), default=DEFAULT_GATE, metavar="P",
                   help=f"chi-square gate probability per sensor group (default {DEFAULT_GATE})")
    p.add_argument("--no-gating", action="store_true", help="accept every reading")
    p.add_argument("--iterations", type=bounded("iterations"), default=1,
                   help="IEKF iterations per update (default 1: EKF)")
    p.add_argument("--points-per-segment", type=bounded("points_per_segment"), default=POINTS_PER_SEGMENT,
                   help=f"backbone frames per segment (default {POINTS_PER_SEGMENT})")
    p.add_argument("--disks", type=bounded("disks"), default=DISKS_PER_SEGMENT, metavar="N",
                   help=f"disk links per segment in the URDF and /tf (default {DISKS_PER_SEGMENT})")
    p.add_argument("--sigma", type=bounded("sigma"), default=2.0,
                   help="n-sigma of the covariance ellipsoids (default 2)")
    p.add_argument("--lag", type=bounded("lag"), default=0.0, metavar="S",
                   help="also run a fixed-lag smoother over the last S seconds beside the EKF, publishing "
                        "/iscr/estimate/smoothed/{tip,backbone,state,markers} (stamped with their measurement "
                        "time, about S behind; default 0: none)")
    p.add_argument("--no-markers", action="store_true", help="do not publish /iscr/estimate/markers")
    p.add_argument("--marker-rate", type=bounded("marker_rate"), default=MARKER_RATE, metavar="HZ",
                   help=f"at most HZ marker arrays per second, and always at rejections (default {MARKER_RATE:g}, "
                        f"as RViz draws; 0: with every estimate)")
    g = p.add_argument_group("input")
    g.add_argument("--reorder", type=bounded("reorder"), default=REORDER_S, metavar="S",
                   help=f"longest hold of a message in the stamp-order buffer (default {REORDER_S} s; 0: none)")
    g.add_argument("--qos-reliability", choices=["reliable", "best_effort"], default="reliable",
                   help="sensor subscriptions' reliability (default reliable)")
    g.add_argument("--qos-depth", type=bounded("qos_depth"), default=0, metavar="N",
                   help="sensor subscriptions' history depth (default 0: keep all, for replays)")
    g.add_argument("--output-depth", type=bounded("output_depth"), default=OUTPUT_DEPTH, metavar="N",
                   help=f"keep-last depth of the output topics (default {OUTPUT_DEPTH})")
    g.add_argument("--diagnostics-period", type=bounded("diagnostics_period"), default=1.0, metavar="S",
                   help="seconds between /diagnostics reports (default 1)")
    v = p.add_argument_group("rerun")
    v.add_argument("--rrd", type=Path, default=None, metavar="FILE.rrd", help="also write a rerun recording")
    v.add_argument("--spawn", action="store_true", help="also stream to a spawned rerun viewer")
    v.add_argument("--connect", default=None, metavar="URL", help="also stream to a running rerun viewer (gRPC URL)")
    v.add_argument("--force", action="store_true", help="replace an existing --rrd file")
    p.add_argument("--ros-args", nargs=argparse.REMAINDER, default=None, metavar="ARG",
                   help="ROS arguments for rclpy, e.g. --ros-args -p reorder:=0.05 -r __node:=estimator (last)")
    p.set_defaults(func=run)


class _Viewer:
    """The rerun viewer of ``--rrd/--spawn/--connect``, opened at the first estimate (for its robot)."""

    def __init__(self, opts: OutputOptions) -> None:
        self.opts = opts
        self.viewer: Any = None

    def log(self, est: TrackEstimate) -> None:
        if self.viewer is None:
            from ...viz.rerun_log import LiveViewer
            o = self.opts
            self.viewer = LiveViewer(est.robot, rrd=o.rrd, spawn=o.spawn, connect=o.connect, sigma=o.sigma,
                                     points_per_segment=o.points_per_segment)
        self.viewer.log(est)

    def log_smoothed(self, est: Any) -> None:
        if self.viewer is not None:  # opened by the EKF's first estimate, which comes first
            self.viewer.log_smoothed(est)

    def close(self) -> None:
        if self.viewer is not None:
            self.viewer.close()


def run(args: argparse.Namespace) -> int:
    from ...kinematics.robot import Robot
    from ..preflight import file_input
    opts = OutputOptions.from_args(args)
    outs = opts.check([file_input(args.robot, "robot description")])  # the rerun file is written in place
    outs.discard()
    if args.robot is not None:
        Robot.from_yaml(args.robot)  # a bad description fails here, before ROS starts
    from ...ros.config import NodeConfig
    from ...ros.node import run_node
    from ...ros.runtime import require_rclpy
    require_rclpy()
    config = NodeConfig(robot=str(args.robot) if args.robot is not None else "", motion=args.motion,
                        tendon_bias=args.tendon_bias, gate=float(args.gate), no_gating=args.no_gating,
                        iterations=int(args.iterations), points_per_segment=int(args.points_per_segment),
                        disks=int(args.disks), sigma=float(args.sigma), reorder=float(args.reorder),
                        qos_reliability=args.qos_reliability, qos_depth=int(args.qos_depth),
                        output_depth=int(args.output_depth), markers=not args.no_markers,
                        marker_rate=float(args.marker_rate),
                        diagnostics_period=float(args.diagnostics_period), lag=float(args.lag))
    viewer = _Viewer(opts) if opts.viewer else None
    try:
        run_node(config, args.ros_args, on_estimate=viewer.log if viewer else None,
                 on_smoothed=viewer.log_smoothed if viewer else None)
    finally:
        if viewer is not None:
            viewer.close()
    return 0
