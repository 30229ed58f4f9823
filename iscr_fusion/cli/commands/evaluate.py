"""``iscr-fusion evaluate``: tip and backbone error, NEES and coverage of an estimate bag."""

from __future__ import annotations

import argparse
import os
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
    p.add_argument("--name", type=plot_name, default=None, help="label for the table and plot files")
    p.add_argument("--force", action="store_true", help="replace existing plot files")
    p.set_defaults(func=run)


def plot_name(text: str) -> str:
    """An argparse type: a label usable in file names (no '/', printable, at most 100 characters)."""
    if not text or "/" in text or "\0" in text or not text.isprintable() or len(text) > 100 or text in (".", ".."):
        raise argparse.ArgumentTypeError(f"must be a printable label without '/' of at most 100 characters, "
                                         f"got {text!r}")
    return text


def evaluate_bags(est_bag: Path, truth_bag: Path | None = None, robot: Robot | None = None) -> Evaluation:
    """Read an estimate bag (and a truth bag: else the estimate bag's own truth topics) and evaluate."""
    from ...evaluation.metrics import evaluate_track, guess_segments
    from ...io.bags import read_estimates, read_recording
    track = read_estimates(est_bag)
    if not len(track.t_ns):
        raise IscrFusionError(f"{est_bag}: holds no estimates (a session that received no valid packet?)")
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
    return evaluate_track(track, truth_tip, truth_bb, robot, n_seg)


def run(args: argparse.Namespace) -> int:
    from ...kinematics.robot import Robot
    from ...viz.plots import plot_files
    from ..outputs import writing
    from ..preflight import OUT_FOLDER, bag_input, file_input, files_in, preflight
    name = args.name or Path(os.path.abspath(args.est_bag)).name
    plots = files_in(args.plots, plot_files(name), "--plots") if args.plots is not None else []
    outs = preflight([bag_input(args.est_bag, "estimate bag"), bag_input(args.truth, "truth bag"),
                      file_input(args.robot, "robot description")], plots, args.force)
    robot = Robot.from_yaml(args.robot) if args.robot else None
    written: list[Path] = []
    with outs, writing():
        ev = evaluate_bags(args.est_bag, args.truth, robot)
        if plots:
            from ...viz.plots import plot
            folder = outs.staged(plots[0].path)
            plot(ev, folder if plots[0].kind == OUT_FOLDER else folder.parent, name)
            written = [args.plots / f for f in plot_files(name)]
        outs.commit()
    print(ev.to_json() if args.json else ev.table(name))
    for p in written:
        if not args.json:
            print(f"  wrote {p}")
    return 0
