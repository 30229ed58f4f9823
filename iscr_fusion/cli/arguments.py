"""Arguments shared by several subcommands."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..conventions import DEFAULT_PROPAGATION, POINTS_PER_SEGMENT
from ..resources import robot_file
from .options import MOTION_CHOICES, PROPAGATION_CHOICES, STORAGE_CHOICES, count, positive, within

WINDOW_S = 1e9
"""Largest ``|--start|``, ``|--end|`` [s] (31 years)."""

MAX_POINTS_PER_SEGMENT = 1000
"""Largest ``--points-per-segment`` / ``--frames-per-segment``."""


def robot(p: argparse.ArgumentParser, required: bool = True) -> None:
    """``--robot ROBOT.yaml`` (optional commands default to the shipped robot)."""
    if required:
        p.add_argument("--robot", required=True, type=Path, metavar="ROBOT.yaml",
                       help="robot description (datasets/README.md section 2)")
    else:
        p.add_argument("--robot", type=Path, default=None, metavar="ROBOT.yaml",
                       help="robot description (default: the shipped iscr robot, datasets/robots/iscr.yaml)")


def robot_path(given: Path | None) -> Path:
    """The ``--robot`` given, or the shipped default robot."""
    return given if given is not None else robot_file()


def storage(p: argparse.ArgumentParser) -> None:
    """``--storage``."""
    p.add_argument("--storage", choices=list(STORAGE_CHOICES), default=None,
                   help="output storage (default: ros1 for an --out ending in .bag, else mcap)")


def propagation(p: argparse.ArgumentParser) -> None:
    """``--propagation linear|unscented``."""
    p.add_argument("--propagation", choices=list(PROPAGATION_CHOICES), default=DEFAULT_PROPAGATION,
                   help="state covariance to tip and backbone: first-order (linear) or by sigma points "
                        f"(unscented; means unchanged); default {DEFAULT_PROPAGATION}")


def estimator(p: argparse.ArgumentParser, bag_required: bool = True) -> None:
    """Input, output and model flags of ``track``, ``smooth`` and ``static``."""
    from .batch import add_arguments
    p.add_argument("bags", nargs="+" if bag_required else "*", type=Path, metavar="BAG",
                   help="input recording: ROS 1 .bag or ROS 2 folder (sqlite3 or mcap); several with --out-dir")
    robot(p)
    p.add_argument("--out", type=Path, default=None, metavar="OUT_BAG",
                   help="estimate bag (datasets/README.md section 4)")
    p.add_argument("--with-truth", action="store_true",
                   help="copy the recording's truth topics (/iscr/truth/*) into the estimate bag, so that "
                        "'evo_ape bag2 OUT /iscr/truth/tip /iscr/estimate/tip' compares them")
    add_arguments(p)
    storage(p)
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.add_argument("--start", type=within(-WINDOW_S, WINDOW_S), default=None, metavar="S",
                   help="skip messages before S seconds into the bag")
    p.add_argument("--end", type=within(-WINDOW_S, WINDOW_S), default=None, metavar="S",
                   help="stop at S seconds into the bag")
    p.add_argument("--motion", choices=list(MOTION_CHOICES), default=None,
                   help="process model (default: the description's motion, else random_walk)")
    p.add_argument("--tendon-bias", action="store_true", help="estimate a bias per tendon with bias_sigma")
    p.add_argument("--points-per-segment", type=count(2, MAX_POINTS_PER_SEGMENT), default=POINTS_PER_SEGMENT,
                   help=f"backbone frames per segment in the output (default {POINTS_PER_SEGMENT})")
    propagation(p)
    p.add_argument("--rrd", type=Path, default=None, metavar="FILE.rrd", help="write a rerun recording")
    p.add_argument("--spawn", action="store_true", help="also stream to a spawned rerun viewer")
    p.add_argument("--connect", default=None, metavar="URL", help="also stream to a running rerun viewer (gRPC URL)")
    p.add_argument("--sigma", type=positive(float, 100.0), default=2.0,
                   help="n-sigma of the covariance ellipsoids in rerun and in the bag's markers (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    g = p.add_argument_group("custom strings message (instead of sensor_msgs/JointState)")
    g.add_argument("--strings-msg", type=Path, default=None, metavar="FILE.msg", help="its .msg definition")
    g.add_argument("--strings-type", default=None, metavar="PKG/msg/NAME", help="its type name")
    g.add_argument("--values-field", default=None, metavar="FIELD", help="field with the readings [m]")
    g.add_argument("--names-field", default=None, metavar="FIELD",
                   help="field with the string names (default: values in description order)")
