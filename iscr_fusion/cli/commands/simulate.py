"""``iscr-fusion simulate``: a recording with its truth (modal or Cosserat rod) as a bag."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ...conventions import TRUTH_FRAMES_PER_SEGMENT
from .. import arguments
from ..options import OutputOptions, count, one_of, positive, probability, seed
from ..outputs import writing
from ..preflight import file_input

MAX_DURATION_S = 86400.0
"""Largest ``--duration`` [s] (memory bounds it further: ``simulation.simulate.check_size``)."""
MAX_RATE_HZ = 10000.0
"""Largest ``--rate`` and ``--joint-rate`` [Hz]."""

DEFAULT_DURATION_S = 10.0
"""Simulated seconds when neither ``--duration`` nor the scenario gives them."""

Truth = Literal["modal", "cosserat"]
"""The truth of a simulation: the modal model, or a quasi-static Cosserat rod."""
TRUTH_CHOICES: tuple[Truth, ...] = ("modal", "cosserat")
"""The values of :data:`Truth`."""
TruthMotion = Literal["smooth", "random_walk"]
"""The modal truth's motion: smooth sinusoids, or the estimators' random walk."""
TRUTH_MOTION_CHOICES: tuple[TruthMotion, ...] = ("smooth", "random_walk")
"""The values of :data:`TruthMotion`."""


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
    p.add_argument("--truth", choices=list(TRUTH_CHOICES), default="modal")
    p.add_argument("--truth-motion", choices=list(TRUTH_MOTION_CHOICES), default="smooth",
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


@dataclass(frozen=True)
class SimulateOptions:
    """``simulate``: the robot description, the scenario (None: none), the duration [s] (None: the
    scenario's, else :data:`DEFAULT_DURATION_S`), the strings and joints rates [Hz], the seed, the
    truth (``modal`` or ``cosserat``) and the modal truth's motion, the outlier and dropout
    probabilities, tendon biases, truth frames per segment, and the output bag."""

    robot: Path
    scenario: Path | None
    duration_s: float | None
    rate_hz: float
    joint_rate_hz: float | None
    seed: int
    truth: Truth
    truth_motion: TruthMotion
    outlier_rate: float
    dropout_rate: float
    tendon_bias: bool
    frames_per_segment: int
    output: OutputOptions

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SimulateOptions:
        """From the parsed arguments (``--robot`` defaults to the shipped robot)."""
        return cls(arguments.robot_path(args.robot), args.scenario, args.duration, float(args.rate), args.joint_rate,
                   int(args.seed), one_of(args.truth, TRUTH_CHOICES, "--truth"),
                   one_of(args.truth_motion, TRUTH_MOTION_CHOICES, "--truth-motion"), float(args.outlier_rate),
                   float(args.dropout_rate), bool(args.tendon_bias), int(args.frames_per_segment),
                   OutputOptions.from_args(args))


def run(args: argparse.Namespace) -> int:
    return simulate_command(SimulateOptions.from_args(args))


def simulate_command(opts: SimulateOptions) -> int:
    """Simulate and write the bag (after the pre-flight); the exit status."""
    out = opts.output
    outs = out.check([file_input(opts.robot, "robot description"), file_input(opts.scenario, "scenario")])
    from ...io.writer import write_simulation
    from ...kinematics.robot import Robot
    from ...simulation.scenario import Scenario
    from ...simulation.simulate import check_size, simulate
    from ..progress import Progress
    robot = Robot.from_yaml(opts.robot)
    scenario = Scenario.from_yaml(opts.scenario) if opts.scenario else None
    duration = opts.duration_s or (scenario.duration if scenario and scenario.duration else DEFAULT_DURATION_S)
    check_size(robot, duration, opts.rate_hz, opts.joint_rate_hz, opts.frames_per_segment)
    with Progress("simulate", quiet=out.quiet, unit="sample") as bar:
        sim = simulate(robot, duration=duration, rate=opts.rate_hz, seed=opts.seed, truth=opts.truth,
                       scenario=scenario, joint_rate=opts.joint_rate_hz, outlier_rate=opts.outlier_rate,
                       dropout_rate=opts.dropout_rate, tendon_bias=opts.tendon_bias,
                       frames_per_segment=opts.frames_per_segment, truth_motion=opts.truth_motion,
                       progress=bar.callback)
    for w in sim.warnings:
        sys.stderr.write(f"iscr-fusion simulate: warning: {w}\n")
    if out.out is None:
        raise ValueError("internal: simulate's --out is required")
    with outs, writing():
        write_simulation(sim, outs.staged(out.out), storage=out.storage)
        outs.commit()
    if not out.quiet:
        print(f"wrote {out.out} ({out.storage}): {len(sim.strings)} strings messages, {len(sim.joints)} joints "
              f"messages, {duration:g} s, truth {opts.truth}"
              + (f", scenario {scenario.name}" if scenario else "")
              + (f", {sim.counts['outliers']} outliers" if opts.outlier_rate else "")
              + (f", {sim.counts['dropouts']} dropouts" if opts.dropout_rate else ""))
    return 0
