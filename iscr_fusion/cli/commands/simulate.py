"""``iscr-fusion simulate``: a recording with its truth (modal or Cosserat rod) as a bag."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ...conventions import TRUTH_FRAMES_PER_SEGMENT
from ...errors import OutputError
from ...parallel import IN_PROCESS, Engine
from .. import arguments
from ..batch import cluster_argument, engine_of
from ..options import OutputOptions, count, one_of, positive, probability, seed
from ..outputs import writing
from ..preflight import OUT_FOLDER, Output, file_input, preflight

MAX_DURATION_S = 86400.0
"""Largest ``--duration`` [s] (memory bounds it further: ``simulation.simulate.check_size``)."""
MAX_RATE_HZ = 10000.0
"""Largest ``--rate`` and ``--joint-rate`` [Hz]."""

DEFAULT_DURATION_S = 10.0
"""Simulated seconds when neither ``--duration`` nor the scenario gives them."""
MAX_SEEDS = 100000
"""Most recordings of one ``--seeds A..B``."""


def seed_range(text: str) -> range:
    """An argparse type: ``A..B``, the seeds A to B inclusive (each 0 to 2^32 - 1)."""
    a, sep, b = text.partition("..")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected A..B (for example 0..9), got {text[:40]!r}")
    lo, hi = seed(a), seed(b)
    if hi < lo:
        raise argparse.ArgumentTypeError(f"the last seed {hi} is below the first {lo}")
    if hi - lo + 1 > MAX_SEEDS:
        raise argparse.ArgumentTypeError(f"at most {MAX_SEEDS} seeds at once, got {hi - lo + 1}")
    return range(lo, hi + 1)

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
    p.add_argument("--seeds", type=seed_range, default=None, metavar="A..B",
                   help="one recording per seed A to B (inclusive): --out names a new folder that gets "
                        "seed<N> bags; run on --jobs N local workers or a --cluster")
    p.add_argument("--jobs", type=count(1, 1024), default=1, metavar="N",
                   help="with --seeds: N seeds at a time on a local Dask cluster (default 1)")
    cluster_argument(p)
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
    probabilities, tendon biases, truth frames per segment, the output bag, and ``--seeds`` (one
    recording per seed in the folder ``--out``) with where they run (``--jobs``, ``--cluster``)."""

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
    seeds: range | None = None
    engine: Engine = IN_PROCESS

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SimulateOptions:
        """From the parsed arguments (``--robot`` defaults to the shipped robot)."""
        return cls(arguments.robot_path(args.robot), args.scenario, args.duration, float(args.rate), args.joint_rate,
                   int(args.seed), one_of(args.truth, TRUTH_CHOICES, "--truth"),
                   one_of(args.truth_motion, TRUTH_MOTION_CHOICES, "--truth-motion"), float(args.outlier_rate),
                   float(args.dropout_rate), bool(args.tendon_bias), int(args.frames_per_segment),
                   OutputOptions.from_args(args), args.seeds, engine_of(args))


def run(args: argparse.Namespace) -> int:
    return simulate_command(SimulateOptions.from_args(args))


def _setting(opts: SimulateOptions) -> tuple[Any, Any, float]:
    """The robot, the scenario (or None) and the duration [s] of the simulation, size-checked."""
    from ...kinematics.robot import Robot
    from ...simulation.scenario import Scenario
    from ...simulation.simulate import check_size
    robot = Robot.from_yaml(opts.robot)
    scenario = Scenario.from_yaml(opts.scenario) if opts.scenario else None
    duration = opts.duration_s or (scenario.duration if scenario and scenario.duration else DEFAULT_DURATION_S)
    check_size(robot, duration, opts.rate_hz, opts.joint_rate_hz, opts.frames_per_segment)
    return robot, scenario, float(duration)


def _simulate(opts: SimulateOptions, robot: Any, scenario: Any, duration: float, seed_value: int,
              progress: Any = None) -> Any:
    from ...simulation.simulate import simulate
    return simulate(robot, duration=duration, rate=opts.rate_hz, seed=seed_value, truth=opts.truth,
                    scenario=scenario, joint_rate=opts.joint_rate_hz, outlier_rate=opts.outlier_rate,
                    dropout_rate=opts.dropout_rate, tendon_bias=opts.tendon_bias,
                    frames_per_segment=opts.frames_per_segment, truth_motion=opts.truth_motion,
                    progress=progress)


def simulate_command(opts: SimulateOptions) -> int:
    """Simulate and write the bag (after the pre-flight); the exit status."""
    if opts.seeds is not None:
        return simulate_seeds(opts)
    out = opts.output
    outs = out.check([file_input(opts.robot, "robot description"), file_input(opts.scenario, "scenario")])
    from ...io.writer import write_simulation
    from ..progress import Progress
    robot, scenario, duration = _setting(opts)
    with Progress("simulate", quiet=out.quiet, unit="sample") as bar:
        sim = _simulate(opts, robot, scenario, duration, opts.seed, bar.callback)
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


def seed_output(folder: Path, seed_value: int, storage: str) -> Path:
    """The bag of one seed in a ``--seeds`` folder: ``seed<N>`` (``seed<N>.bag`` for ROS 1)."""
    return folder / (f"seed{seed_value}.bag" if storage == "ros1" else f"seed{seed_value}")


def simulate_seed(opts: SimulateOptions, seed_value: int, out: str) -> str:
    """One task of ``--seeds``: simulate with ``seed_value`` and write ``out``; its warnings, one per line.

    The recording depends only on the options and the seed, never on the worker that runs it.
    What an earlier attempt of this task left at ``out`` (a private staged path) is replaced."""
    import shutil

    from ...io.writer import write_simulation
    robot, scenario, duration = _setting(opts)
    sim = _simulate(opts, robot, scenario, duration, seed_value)
    target = Path(out)
    if target.is_dir():
        shutil.rmtree(target)
    elif target.exists():
        target.unlink()
    with writing():
        write_simulation(sim, target, storage=opts.output.storage)
    return "\n".join(f"seed {seed_value}: {w}" for w in sim.warnings)


def simulate_seeds(opts: SimulateOptions) -> int:
    """``--seeds A..B``: one recording per seed in the new folder ``--out``, written all or nothing."""
    import os
    from dataclasses import replace

    from ...parallel import run_tasks
    from ..progress import Progress
    out = opts.output
    if out.out is None:
        raise OutputError("--seeds needs --out FOLDER")
    if str(out.out).endswith(".bag"):
        raise OutputError(f"{out.out}: with --seeds, --out names a folder of bags, not a .bag file")
    assert opts.seeds is not None
    _setting(opts)  # the robot, the scenario and the size refused here, before any task
    folder_out = Path(os.path.abspath(out.out))
    task_opts = replace(opts, robot=Path(os.path.abspath(opts.robot)),
                        scenario=None if opts.scenario is None else Path(os.path.abspath(opts.scenario)))
    inputs = [file_input(opts.robot, "robot description"), file_input(opts.scenario, "scenario")]
    with preflight(inputs, [Output(folder_out, "--out", OUT_FOLDER)], out.force) as outs:
        folder = outs.staged(folder_out)
        folder.mkdir()
        tasks = [(task_opts, n, str(seed_output(folder, n, out.storage))) for n in opts.seeds]
        with Progress("simulate", quiet=out.quiet, unit="seed", total=len(tasks)) as bar:
            warnings = run_tasks(simulate_seed, tasks, opts.engine, lambda i, _: bar.update(),
                                 name="simulate", quiet=out.quiet)
        for w in warnings:
            if w:
                sys.stderr.write("".join(f"iscr-fusion simulate: warning: {line}\n" for line in w.splitlines()))
        outs.commit()
    if not out.quiet:
        print(f"wrote {out.out} ({out.storage}): {len(tasks)} recordings, seeds {opts.seeds.start}.."
              f"{opts.seeds.stop - 1}, truth {opts.truth}"
              + (f" ({opts.engine.describe()})" if opts.engine.distributed else ""))
    return 0
