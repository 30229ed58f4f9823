"""The ``iscr-fusion`` command line (conventions section 5).

Exit status 0 on success and 2 on bad input, with one error line on stderr and no traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, NoReturn

from .errors import IscrFusionError

DEFAULT_ROBOT = Path(__file__).resolve().parents[1] / "datasets" / "robots" / "iscr.yaml"


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(2)


def _robot_arg(p: argparse.ArgumentParser, required: bool = True) -> None:
    p.add_argument("--robot", required=required, type=Path, metavar="ROBOT.yaml",
                   help="robot description (conventions section 2)")


def _cmd_summary(args: argparse.Namespace) -> int:
    from .robot import Robot
    print(Robot.from_yaml(args.robot).summary())
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from .analysis import analyze_robot
    from .robot import Robot
    robot = Robot.from_yaml(args.robot)
    print(analyze_robot(robot, samples=args.samples, seed=args.seed, bend_deg=args.bend_deg).format())
    return 0


def _positive(kind: type = float) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if v <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return v
    return parse


def _probability(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 <= v < 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return v


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .progress import Progress
    from .robot import Robot
    from .scenario import Scenario
    from .simulate import simulate, write_simulation
    robot = Robot.from_yaml(args.robot)
    scenario = Scenario.from_yaml(args.scenario) if args.scenario else None
    _check_outputs(args)
    duration = args.duration or (scenario.duration if scenario and scenario.duration else 10.0)
    with Progress("simulate", quiet=args.quiet, unit="sample") as bar:
        sim = simulate(robot, duration=duration, rate=args.rate, seed=args.seed, truth=args.truth,
                       scenario=scenario, joint_rate=args.joint_rate, outlier_rate=args.outlier_rate,
                       dropout_rate=args.dropout_rate, tendon_bias=args.tendon_bias,
                       frames_per_segment=args.frames_per_segment, truth_motion=args.truth_motion,
                       progress=bar.callback)
    for w in sim.warnings:
        sys.stderr.write(f"iscr-fusion simulate: warning: {w}\n")
    write_simulation(sim, args.out, storage=args.storage, force=args.force)
    if not args.quiet:
        print(f"wrote {args.out} ({args.storage}): {len(sim.strings)} strings messages, {len(sim.joints)} joints "
              f"messages, {duration:g} s, truth {args.truth}"
              + (f", scenario {scenario.name}" if scenario else "")
              + (f", {sim.counts['outliers']} outliers" if args.outlier_rate else "")
              + (f", {sim.counts['dropouts']} dropouts" if args.dropout_rate else ""))
    return 0


def _check_outputs(args: argparse.Namespace) -> None:
    """Before any work: refuse an existing ``--out``/``--rrd`` (unless ``--force``), an unreachable
    ``--connect`` viewer and ``--spawn`` without a display."""
    for path in (args.out, getattr(args, "rrd", None)):
        if path is not None and Path(path).exists() and not args.force:
            raise IscrFusionError(f"{path}: exists already (use --force to replace it)")
    if getattr(args, "connect", None):
        from .viz import check_viewer
        check_viewer(args.connect)
    if getattr(args, "spawn", False):
        from .viz import check_display
        check_display()


def _read_input(args: argparse.Namespace):
    from .bag import BagError, read_for_robot
    from .robot import Robot
    robot = Robot.from_yaml(args.robot)
    _check_outputs(args)
    if args.out is not None and args.out.resolve() == Path(args.bag).resolve():
        raise BagError(f"{args.out}: the output would replace the input")
    custom = None
    if args.strings_msg is not None:
        from .bag import CustomStrings
        if not args.strings_type or not args.values_field:
            raise BagError("--strings-msg needs --strings-type and --values-field")
        custom = CustomStrings.from_file(args.strings_msg, args.strings_type, args.values_field, args.names_field)
    rec = read_for_robot(args.bag, robot, args.start, args.end, custom)
    if not rec.strings:
        raise BagError(f"{args.bag}: no {robot.topics['strings']} messages (in the time window)")
    return robot, rec


def _finish(args: argparse.Namespace, robot, rec, res, log_viewer: bool = True) -> int:
    """Write the estimate bag (and the rerun recording when ``log_viewer``) and print the summary."""
    from .bag import write_estimates
    from .pipeline import summary_text, to_estimates
    viewer = log_viewer and (args.rrd is not None or getattr(args, "spawn", False) or getattr(args, "connect", None))
    ests = to_estimates(robot, res, args.points_per_segment) if args.out is not None or viewer else []
    if args.out is not None:
        write_estimates(args.out, ests, robot.base_frame, storage=args.storage, force=args.force)
    if viewer:
        from .viz import log_run
        log_run(robot, rec, res, ests, rrd=args.rrd, spawn=getattr(args, "spawn", False),
                connect=getattr(args, "connect", None), sigma=args.sigma)
    if not args.quiet:
        print(summary_text(res, rec))
        if args.out is not None:
            print(f"  wrote {args.out} ({args.storage}, {len(ests)} estimates)")
        if args.rrd is not None:
            print(f"  wrote {args.rrd}")
    return 0


def _cmd_track(args: argparse.Namespace) -> int:
    from .progress import Progress
    if args.udp:
        from .live import run_live
        return run_live(args)
    if args.bag is None:
        raise IscrFusionError("track needs a BAG or --udp HOST:PORT")
    robot, rec = _read_input(args)
    from .pipeline import run_tracker
    with Progress("track", quiet=args.quiet, unit="msg") as bar:
        res = run_tracker(robot, rec, motion=args.motion, gate=None if args.no_gating else args.gate,
                          iterations=args.iterations, tendon_bias=args.tendon_bias, progress=bar.callback)
    return _finish(args, robot, rec, res)


def _cmd_smooth(args: argparse.Namespace) -> int:
    from .progress import Progress
    from .smoother import Smoother
    robot, rec = _read_input(args)
    sm = Smoother(robot, motion=args.motion, tendon_bias=args.tendon_bias, robust=args.robust,
                  max_iterations=args.max_iterations)
    with Progress("smooth", quiet=args.quiet, unit="step") as bar:
        res = sm.smooth_incremental(rec, args.window, bar.callback) if args.window else sm.smooth(rec, bar.callback)
    return _finish(args, robot, rec, res)


def _cmd_static(args: argparse.Namespace) -> int:
    from .pipeline import run_static
    from .progress import Progress
    robot, rec = _read_input(args)
    with Progress("static", quiet=args.quiet, unit="msg") as bar:
        res = run_static(robot, rec, progress=bar.callback)
    return _finish(args, robot, rec, res)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .evaluate import evaluate_bags, plot
    from .robot import Robot
    robot = Robot.from_yaml(args.robot) if args.robot else None
    ev = evaluate_bags(args.est_bag, args.truth, robot)
    name = args.name or Path(args.est_bag).name
    if args.json:
        print(ev.to_json())
    else:
        print(ev.table(name))
    if args.plots is not None:
        for p in plot(ev, args.plots, name):
            if not args.json:
                print(f"  wrote {p}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo
    return run_demo(args)


def _estimator_args(p: argparse.ArgumentParser, bag_required: bool = True) -> None:
    p.add_argument("bag", nargs=None if bag_required else "?", type=Path, metavar="BAG",
                   help="input recording: ROS 1 .bag or ROS 2 folder (sqlite3 or mcap)")
    _robot_arg(p)
    p.add_argument("--out", type=Path, default=None, metavar="OUT_BAG", help="estimate bag (conventions section 4)")
    p.add_argument("--storage", choices=["mcap", "sqlite3", "ros1"], default="mcap", help="output storage (default mcap)")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.add_argument("--start", type=float, default=None, metavar="S", help="skip messages before S seconds into the bag")
    p.add_argument("--end", type=float, default=None, metavar="S", help="stop at S seconds into the bag")
    p.add_argument("--motion", choices=["random_walk", "constant_velocity"], default="random_walk",
                   help="process model (default random_walk)")
    p.add_argument("--tendon-bias", action="store_true", help="estimate a bias per tendon with bias_sigma")
    p.add_argument("--points-per-segment", type=int, default=21, help="backbone frames per segment in the output")
    p.add_argument("--rrd", type=Path, default=None, metavar="FILE.rrd", help="write a rerun recording")
    p.add_argument("--spawn", action="store_true", help="also stream to a spawned rerun viewer")
    p.add_argument("--connect", default=None, metavar="URL", help="also stream to a running rerun viewer (gRPC URL)")
    p.add_argument("--sigma", type=float, default=2.0, help="n-sigma of the covariance ellipsoids in rerun (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    g = p.add_argument_group("custom strings message (instead of sensor_msgs/JointState)")
    g.add_argument("--strings-msg", type=Path, default=None, metavar="FILE.msg", help="its .msg definition")
    g.add_argument("--strings-type", default=None, metavar="PKG/msg/NAME", help="its type name")
    g.add_argument("--values-field", default=None, metavar="FIELD", help="field with the readings [m]")
    g.add_argument("--names-field", default=None, metavar="FIELD",
                   help="field with the string names (default: values in description order)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = _Parser(prog="iscr-fusion",
                     description="State estimation for continuum robots with string potentiometers: "
                                 "simulate recordings, track (EKF) and smooth (factor graph) them, "
                                 "analyse sensor designs, evaluate estimates.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("summary", help="print the chain, state layout and sensors of a robot description")
    _robot_arg(p)
    p.set_defaults(func=_cmd_summary)

    p = sub.add_parser("analyze", help="observability of the string/tendon design: singular values, rank, "
                                      "unobservable modes, tip standard deviation",
                       description="Per segment: singular values of the noise-whitened reading Jacobian, its "
                                   "rank and condition number, the modes unobservable without a prior, and the "
                                   "posterior tip-position standard deviation [mm] from strings alone, from all "
                                   "sensors, and with the prior, at the straight shape and over bent shapes.")
    _robot_arg(p)
    p.add_argument("--samples", type=int, default=20, help="number of random bent shapes (default 20)")
    p.add_argument("--bend-deg", type=float, default=60.0, help="typical bend of the sampled shapes [deg]")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_cmd_analyze)

    p = sub.add_parser("simulate", help="simulate a recording (modal or Cosserat-rod truth) as a bag",
                       description="Simulate string, tendon and encoder readings with their truth (tip and "
                                   "backbone topics) and write them as a bag (conventions section 3). Modal "
                                   "truth follows the modal model; Cosserat truth is a quasi-static rod with "
                                   "shear and extension under the scenario's tendon tensions and tip loads.")
    _robot_arg(p)
    p.add_argument("--out", required=True, type=Path, metavar="BAG", help="output bag (folder for ROS 2, file for ROS 1)")
    p.add_argument("--duration", type=_positive(), default=None, metavar="S",
                   help="seconds (default: the scenario's duration, else 10)")
    p.add_argument("--rate", type=_positive(), default=50.0, metavar="HZ", help="strings topic rate (default 50)")
    p.add_argument("--joint-rate", type=_positive(), default=None, metavar="HZ",
                   help="joints topic rate (default: --rate)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--truth", choices=["modal", "cosserat"], default="modal")
    p.add_argument("--truth-motion", choices=["smooth", "random_walk"], default="smooth",
                   help="modal truth: smooth sinusoids (default) or the estimators' random-walk model")
    p.add_argument("--scenario", type=Path, default=None, metavar="FILE",
                   help="loads and motions (datasets/scenarios/*.yaml); cosserat default: unloaded_motion")
    p.add_argument("--outlier-rate", type=_probability, default=0.0, metavar="P", help="per-reading outlier probability")
    p.add_argument("--dropout-rate", type=_probability, default=0.0, metavar="P", help="per-reading dropout probability")
    p.add_argument("--tendon-bias", action="store_true", help="add a random-walk bias to tendons with bias_sigma")
    p.add_argument("--frames-per-segment", type=int, default=51, help="truth backbone frames per segment (default 51)")
    p.add_argument("--storage", choices=["mcap", "sqlite3", "ros1"], default="mcap")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("track", help="online EKF over a recording (or live UDP input); writes an estimate bag",
                       description="Causal EKF tracking (filterpy) of the joint angles and modal coefficients, "
                                   "with chi-square gating per sensor group. Replays BAG, or listens for the "
                                   "robot's UDP sensor packets with --udp (format: datasets/README.md).")
    _estimator_args(p, bag_required=False)
    p.add_argument("--gate", type=_probability, default=0.9999, metavar="P",
                   help="chi-square gate probability per sensor group (default 0.9999)")
    p.add_argument("--no-gating", action="store_true", help="accept every reading")
    p.add_argument("--iterations", type=int, default=1, help="IEKF iterations per update (default 1: EKF)")
    p.add_argument("--udp", default=None, metavar="HOST:PORT", help="listen for live UDP sensor packets")
    p.add_argument("--max-packets", type=int, default=None, help="with --udp: stop after this many packets")
    p.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                   help="with --udp: stop when no packet arrived for S seconds")
    p.set_defaults(func=_cmd_track)

    p = sub.add_parser("smooth", help="offline factor-graph smoothing (gtsam) of a whole recording",
                       description="Builds a factor graph (one state per strings message; string, tendon and "
                                   "encoder factors; process factors), optimises it and writes means with "
                                   "marginal covariances, propagated to the tip and backbone.")
    _estimator_args(p)
    p.add_argument("--robust", choices=["huber", "cauchy"], default=None,
                   help="robust measurement noise; cauchy rejects glitches, huber only bounds their pull")
    p.add_argument("--window", type=_positive(), default=None, metavar="S",
                   help="fixed-lag smoothing with an S-second window (gtsam IncrementalFixedLagSmoother)")
    p.add_argument("--max-iterations", type=int, default=30)
    p.set_defaults(func=_cmd_smooth)

    p = sub.add_parser("static", help="the per-sample static solve (the seed's baseline) over a recording",
                       description="Solves l(c) = l* per strings message (Gauss-Newton with the prior, the most "
                                   "recent encoder and tendon readings); no motion model.")
    _estimator_args(p)
    p.set_defaults(func=_cmd_static)

    p = sub.add_parser("evaluate", help="tip and backbone error, NEES and 2-sigma coverage of an estimate bag",
                       description="Compares an estimate bag (conventions section 4) with the truth of a "
                                   "simulated bag: tip position/orientation error (mean, RMS, max), backbone "
                                   "error along arc length, tip NEES with its chi-square band, 2-sigma coverage.")
    p.add_argument("est_bag", type=Path, metavar="EST_BAG")
    p.add_argument("--truth", type=Path, default=None, metavar="TRUTH_BAG", help="simulated bag with /iscr/truth/*")
    p.add_argument("--robot", type=Path, default=None, metavar="ROBOT.yaml",
                   help="description, for backbone coverage (optional)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--plots", type=Path, default=None, metavar="DIR", help="write PNG plots into DIR")
    p.add_argument("--name", default=None, help="label for the table and plot files")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("demo", help="simulate, track, smooth, static-solve and evaluate on the default robot",
                       description="Simulates a Cosserat-truth recording with a tip load that comes and goes, "
                                   "runs the EKF, the smoother and the per-sample static solve, evaluates all "
                                   "three and writes bags, .rrd files, PNG plots and summary.md.")
    p.add_argument("--out", type=Path, default=Path("demo_output"), help="output folder (default demo_output)")
    p.add_argument("--robot", type=Path, default=DEFAULT_ROBOT, metavar="ROBOT.yaml")
    p.add_argument("--duration", type=_positive(), default=20.0, metavar="S")
    p.add_argument("--rate", type=_positive(), default=50.0, metavar="HZ")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_demo)

    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except IscrFusionError as exc:
        sys.stderr.write(f"iscr-fusion {args.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"iscr-fusion {args.command}: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
