"""``iscr-fusion evaluate``: tip and backbone error, NEES and coverage of an estimate bag."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...errors import IscrFusionError

if TYPE_CHECKING:
    from ...evaluation.metrics import Evaluation
    from ...kinematics.robot import Robot


def register(sub: Any) -> None:
    p = sub.add_parser("evaluate", help="tip and backbone error, NEES and 2-sigma coverage of an estimate bag",
                       description="Compares an estimate bag (datasets/README.md section 4) with the truth of a "
                                   "simulated bag: tip position/orientation error (mean, RMS, max), backbone "
                                   "error along arc length, tip NEES with its chi-square band, 2-sigma coverage.")
    p.add_argument("est_bag", type=Path, metavar="EST_BAG")
    p.add_argument("--truth", type=Path, default=None, metavar="TRUTH_BAG", help="simulated bag with /iscr/truth/*")
    p.add_argument("--robot", type=Path, default=None, metavar="ROBOT.yaml",
                   help="description, for backbone coverage (optional)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--plots", type=Path, default=None, metavar="DIR", help="write PNG plots into DIR")
    p.add_argument("--name", default=None, help="label for the table and plot files")
    p.add_argument("--propagation", choices=["linear", "unscented"], default="linear",
                   help="how the backbone covariances are recomputed from the state (with --robot; default linear)")
    p.set_defaults(func=run)


def evaluate_bags(est_bag: Path, truth_bag: Path | None = None, robot: Robot | None = None,
                  propagation: str = "linear") -> Evaluation:
    """Read an estimate bag (and a truth bag: else the estimate bag's own truth topics) and evaluate."""
    from ...evaluation.metrics import evaluate_track, guess_segments
    from ...io.bags import read_estimates, read_recording
    track = read_estimates(est_bag)
    if truth_bag is not None:
        rec = read_recording(truth_bag, set(), require_sensors=False)
        truth_tip, truth_bb = rec.truth_tip, rec.truth_backbone
    else:
        truth_tip, truth_bb = track.truth_tip, track.truth_backbone
    if not truth_tip:
        raise IscrFusionError("no truth: give --truth TRUTH_BAG (a simulated bag with /iscr/truth/tip)")
    n_seg = len(robot.segments) if robot is not None else None
    if n_seg is None and truth_bb and track.backbone:
        n_seg = guess_segments(next(iter(truth_bb.values())), track.backbone[0])
    return evaluate_track(track, truth_tip, truth_bb, robot, n_seg, propagation)


def run(args: argparse.Namespace) -> int:
    from ...kinematics.robot import Robot
    robot = Robot.from_yaml(args.robot) if args.robot else None
    ev = evaluate_bags(args.est_bag, args.truth, robot, args.propagation)
    name = args.name or Path(args.est_bag).name
    print(ev.to_json() if args.json else ev.table(name))
    if args.plots is not None:
        from ...viz.plots import plot
        for p in plot(ev, args.plots, name):
            if not args.json:
                print(f"  wrote {p}")
    return 0
