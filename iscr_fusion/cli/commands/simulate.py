"""``iscr-fusion simulate``: a recording with its truth (modal or Cosserat rod) as a bag."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ...conventions import TRUTH_FRAMES_PER_SEGMENT
from .. import arguments
from ..options import OutputOptions, count, positive, probability, seed
from ..outputs import writing
from ..preflight import file_input

MAX_DURATION_S = 86400.0
"""Largest ``--duration`` [s] (memory bounds it further: ``simulation.simulate.check_size``)."""
MAX_RATE_HZ = 10000.0
"""Largest ``--rate`` and ``--joint-rate`` [Hz]."""

DEFAULT_DURATION_S = 10.0
"""Simulated seconds when neither ``--duration`` nor the scenario gives them."""


def register(sub: Any) -> None:
    p = sub.add_parser("simulate", help="simulate a recording (modal or Cosserat-rod truth) as a bag",
                       description="Simulate string, tendon and encoder readings with their truth (tip and "
                                   "backbone topics) and write them as a bag (datasets/README.md section 3). "
                                   "Modal truth follows the modal model; Cosserat truth is a quasi-static rod "
                                   "with shear and extension under the scenario's tendon tensions and tip loads.")
    arguments.robot(p, required=False)
    p.add_argument("--out", required=True, type=Path, metavar="BAG",
                   help="output bag (folder for ROS 2, file for ROS 1)")
    p.add_argument("--duration", type=positive(float, MAX_DURATION_S), default=None, metavar="S",
                   help=f"seconds (default: the scenario's duration, else {DEFAULT_DURATION_S:g})")
    p.add_argument("--rate", type=positive(float, MAX_RATE_HZ), default=50.0, metavar="HZ",
                   help="strings topic rate (default 50)")
    p.add_argument("--joint-rate", type=positive(float, MAX_RATE_HZ), default=None, metavar="HZ",
                   help="joints topic rate (default: --rate)")
    p.add_argument("--seed", type=seed, default=0, help="random seed, 0 to 2^32 - 1 (default 0)")
    p.add_argument("--truth", choices=["modal", "cosserat"], default="modal")
    p.add_argument("--truth-motion", choices=["smooth", "random_walk"], default="smooth",
                   help="modal truth: smooth sinusoids (default) or the estimators' random-walk model")
    p.add_argument("--scenario", type=Path, default=None, metavar="FILE",
                   help="loads and motions (datasets/scenarios/*.yaml); cosserat default: unloaded_motion")
    p.add_argument("--outlier-rate", type=probability, default=0.0, metavar="P", help="per-reading outlier probability")
    p.add_argument("--dropout-rate", type=probability, default=0.0, metavar="P", help="per-reading dropout probability")
    p.add_argument("--tendon-bias", action="store_true", help="add a random-walk bias to tendons with bias_sigma")
    p.add_argument("--frames-per-segment", type=count(2, arguments.MAX_POINTS_PER_SEGMENT),
                   default=TRUTH_FRAMES_PER_SEGMENT,
                   help=f"truth backbone frames per segment (default {TRUTH_FRAMES_PER_SEGMENT})")
    arguments.storage(p)
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    opts = OutputOptions.from_args(args)
    robot_path = arguments.robot_path(args.robot)
    outs = opts.check([file_input(robot_path, "robot description"), file_input(args.scenario, "scenario")])
    from ...io.writer import write_simulation
    from ...kinematics.robot import Robot
    from ...simulation.scenario import Scenario
    from ...simulation.simulate import check_size, simulate
    from ..progress import Progress
    robot = Robot.from_yaml(robot_path)
    scenario = Scenario.from_yaml(args.scenario) if args.scenario else None
    duration = args.duration or (scenario.duration if scenario and scenario.duration else DEFAULT_DURATION_S)
    check_size(robot, duration, args.rate, args.joint_rate, args.frames_per_segment)
    with Progress("simulate", quiet=opts.quiet, unit="sample") as bar:
        sim = simulate(robot, duration=duration, rate=args.rate, seed=args.seed, truth=args.truth,
                       scenario=scenario, joint_rate=args.joint_rate, outlier_rate=args.outlier_rate,
                       dropout_rate=args.dropout_rate, tendon_bias=args.tendon_bias,
                       frames_per_segment=args.frames_per_segment, truth_motion=args.truth_motion,
                       progress=bar.callback)
    for w in sim.warnings:
        sys.stderr.write(f"iscr-fusion simulate: warning: {w}\n")
    assert opts.out is not None
    with outs, writing():
        write_simulation(sim, outs.staged(opts.out), storage=opts.storage)
        outs.commit()
    if not opts.quiet:
        print(f"wrote {opts.out} ({opts.storage}): {len(sim.strings)} strings messages, {len(sim.joints)} joints "
              f"messages, {duration:g} s, truth {args.truth}"
              + (f", scenario {scenario.name}" if scenario else "")
              + (f", {sim.counts['outliers']} outliers" if args.outlier_rate else "")
              + (f", {sim.counts['dropouts']} dropouts" if args.dropout_rate else ""))
    return 0
