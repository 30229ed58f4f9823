"""``iscr-fusion simulate``: a recording with its truth (modal or Cosserat rod) as a bag."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ...conventions import TRUTH_FRAMES_PER_SEGMENT
from ...errors import OutputError
from .. import arguments
from ..batch import cluster_argument, engine_of
from ..options import OutputOptions, count, positive, probability, seed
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
    inputs = [file_input(robot_path, "robot description"), file_input(args.scenario, "scenario")]
    if args.seeds is not None:
        return run_seeds(args, opts, robot_path, inputs)
    outs = opts.check(inputs)
    from ...io.writer import write_simulation
    from ..progress import Progress
    robot, scenario, duration = _setting(args, robot_path)
    with Progress("simulate", quiet=opts.quiet, unit="sample") as bar:
        sim = _simulate(args, robot, scenario, duration, args.seed, bar.callback)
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


def _setting(args: argparse.Namespace, robot_path: Path) -> tuple[Any, Any, float]:
    """The robot, the scenario (or None) and the duration [s] of a simulation, size-checked."""
    from ...kinematics.robot import Robot
    from ...simulation.scenario import Scenario
    from ...simulation.simulate import check_size
    robot = Robot.from_yaml(robot_path)
    scenario = Scenario.from_yaml(args.scenario) if args.scenario else None
    duration = args.duration or (scenario.duration if scenario and scenario.duration else DEFAULT_DURATION_S)
    check_size(robot, duration, args.rate, args.joint_rate, args.frames_per_segment)
    return robot, scenario, float(duration)


def _simulate(args: argparse.Namespace, robot: Any, scenario: Any, duration: float, seed_value: int,
              progress: Any = None) -> Any:
    from ...simulation.simulate import simulate
    return simulate(robot, duration=duration, rate=args.rate, seed=seed_value, truth=args.truth,
                    scenario=scenario, joint_rate=args.joint_rate, outlier_rate=args.outlier_rate,
                    dropout_rate=args.dropout_rate, tendon_bias=args.tendon_bias,
                    frames_per_segment=args.frames_per_segment, truth_motion=args.truth_motion,
                    progress=progress)


def seed_output(folder: Path, seed_value: int, storage: str) -> Path:
    """The bag of one seed in a ``--seeds`` folder: ``seed<N>`` (``seed<N>.bag`` for ROS 1)."""
    return folder / (f"seed{seed_value}.bag" if storage == "ros1" else f"seed{seed_value}")


def simulate_seed(ns: dict[str, Any], robot_path: str, seed_value: int, out: str, storage: str) -> str:
    """One task of ``--seeds``: simulate with ``seed_value`` and write ``out``; its warnings, one per line.

    The recording depends only on the arguments and the seed, never on the worker that runs it.
    What an earlier attempt of this task left at ``out`` (a private staged path) is replaced."""
    import shutil

    from ...io.writer import write_simulation
    args = argparse.Namespace(**ns)
    robot, scenario, duration = _setting(args, Path(robot_path))
    sim = _simulate(args, robot, scenario, duration, seed_value)
    target = Path(out)
    if target.is_dir():
        shutil.rmtree(target)
    elif target.exists():
        target.unlink()
    with writing():
        write_simulation(sim, target, storage=storage)
    return "\n".join(f"seed {seed_value}: {w}" for w in sim.warnings)


def run_seeds(args: argparse.Namespace, opts: OutputOptions, robot_path: Path, inputs: list[Any]) -> int:
    """``--seeds A..B``: one recording per seed in the new folder ``--out``, written all or nothing."""
    import os

    from ...parallel import run_tasks
    from ..progress import Progress
    if opts.out is None:
        raise OutputError("--seeds needs --out FOLDER")
    if opts.storage == "ros1" and str(opts.out).endswith(".bag"):
        raise OutputError(f"{opts.out}: with --seeds, --out names a folder of bags, not a .bag file")
    engine = engine_of(args)
    _setting(args, robot_path)  # the robot, the scenario and the size refused here, before any task
    out = Path(os.path.abspath(opts.out))
    ns = {k: (Path(os.path.abspath(v)) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "func"}
    with preflight(inputs, [Output(out, "--out", OUT_FOLDER)], opts.force) as outs:
        folder = outs.staged(out)
        folder.mkdir()
        tasks = [(ns, str(Path(os.path.abspath(robot_path))), n, str(seed_output(folder, n, opts.storage)),
                  opts.storage) for n in args.seeds]
        with Progress("simulate", quiet=opts.quiet, unit="seed", total=len(tasks)) as bar:
            warnings = run_tasks(simulate_seed, tasks, engine, lambda i, _: bar.update(),
                                 name="simulate", quiet=opts.quiet)
        for w in warnings:
            if w:
                sys.stderr.write("".join(f"iscr-fusion simulate: warning: {line}\n" for line in w.splitlines()))
        outs.commit()
    if not opts.quiet:
        print(f"wrote {opts.out} ({opts.storage}): {len(tasks)} recordings, seeds {args.seeds.start}.."
              f"{args.seeds.stop - 1}, truth {args.truth}" + (f" ({engine.describe()})" if engine.distributed else ""))
    return 0
