"""``iscr-fusion evaluate``: tip and backbone error, NEES and coverage of an estimate bag.

Several estimate bags (``evaluate EST1 EST2 ... --truth TRUTH [TRUTH2 ...] --jobs N``) are
evaluated in parallel processes into one table: against one truth bag for all of them (e.g.
the EKF, the smoother and the static solve of one recording), or one truth bag each, in order.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...conventions import EST_TIP, SMOOTHED_TOPICS
from ...errors import IscrFusionError

if TYPE_CHECKING:
    from ...evaluation.metrics import Evaluation
    from ...kinematics.robot import Robot


def register(sub: Any) -> None:
    from ..batch import add_arguments
    p = sub.add_parser("evaluate", help="tip and backbone error, NEES and 2-sigma coverage of an estimate bag",
                       description="Compares an estimate bag (datasets/README.md section 4) with the truth of a "
                                   "simulated bag: tip position/orientation error (mean, RMS, max), backbone "
                                   "error along arc length, tip NEES with its chi-square band, 2-sigma coverage. "
                                   "Several estimate bags give one table (--jobs N: in parallel).")
    p.add_argument("est_bags", type=Path, nargs="+", metavar="EST_BAG")
    p.add_argument("--truth", type=Path, nargs="+", default=None, metavar="TRUTH_BAG",
                   help="simulated bag with /iscr/truth/* (one for every EST_BAG, or one per EST_BAG in order)")
    p.add_argument("--robot", type=Path, default=None, metavar="ROBOT.yaml",
                   help="description, for backbone coverage (optional)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--plots", type=Path, default=None, metavar="DIR", help="write PNG plots into DIR")
    p.add_argument("--name", type=plot_name, default=None,
                   help="label for the table and plot files (one EST_BAG)")
    p.add_argument("--force", action="store_true", help="replace existing plot files")
    p.add_argument("--propagation", choices=["linear", "unscented"], default="linear",
                   help="how the backbone covariances are recomputed from the state (with --robot; default linear)")
    add_arguments(p, outputs=False)
    p.set_defaults(func=run)


def plot_name(text: str) -> str:
    """An argparse type: a label usable in file names (no '/', printable, at most 100 characters)."""
    if not text or "/" in text or "\0" in text or not text.isprintable() or len(text) > 100 or text in (".", ".."):
        raise argparse.ArgumentTypeError(f"must be a printable label without '/' of at most 100 characters, "
                                         f"got {text!r}")
    return text


def evaluate_bags(est_bag: Path, truth_bag: Path | None = None, robot: Robot | None = None,
                  propagation: str = "linear") -> Evaluation:
    """Read an estimate bag (and a truth bag: else the estimate bag's own truth topics) and evaluate;
    a bag of ``track --lag`` has its fixed-lag smoother's stream evaluated too (``.smoothed``)."""
    from ...evaluation.metrics import evaluate_track, guess_segments
    from ...io.reader import BagQuery, read_estimates, read_recording
    track = read_estimates(est_bag)
    if not len(track.t_ns):
        raise IscrFusionError(f"{est_bag}: holds no estimates (a session that received no valid packet?)")
    if truth_bag is not None:
        rec = read_recording(truth_bag, BagQuery.truth_only())
        truth_tip, truth_bb = rec.truth_tip, rec.truth_backbone
    else:
        truth_tip, truth_bb = track.truth_tip, track.truth_backbone
    if not truth_tip:
        raise IscrFusionError("no truth: give --truth TRUTH_BAG (a simulated bag with /iscr/truth/tip)")
    n_seg = len(robot.segments) if robot is not None else None
    if n_seg is None and truth_bb and track.backbone:
        n_seg = guess_segments(next(iter(truth_bb.values())), track.backbone[0])
    ev = evaluate_track(track, truth_tip, truth_bb, robot, n_seg, propagation)
    if SMOOTHED_TOPICS[EST_TIP] in track.topics:
        lagged = read_estimates(est_bag, smoothed=True)
        if len(lagged.t_ns):
            ev.smoothed = evaluate_track(lagged, truth_tip, truth_bb, robot, n_seg, propagation)
    return ev


def _truth_of(args: argparse.Namespace, bag: Path) -> Path | None:
    truths = args.truth or []
    if len(truths) <= 1:
        return truths[0] if truths else None
    return Path(dict(zip(map(str, args.est_bags), map(str, truths)))[str(bag)])


def run(args: argparse.Namespace) -> int:
    from ..batch import run_batch
    if args.truth is not None and len(args.truth) not in (1, len(args.est_bags)):
        raise IscrFusionError(f"give one --truth bag, or one per estimate bag ({len(args.est_bags)}), "
                              f"not {len(args.truth)}")
    if args.name is not None and len(args.est_bags) > 1:
        raise IscrFusionError("--name labels one estimate bag (several are labelled by their names)")
    args.bags = args.est_bags
    return run_batch("evaluate", args, run_one, print_one=print_one, as_json=args.json)


def run_one(args: argparse.Namespace) -> tuple[str, Evaluation]:
    """Evaluate one estimate bag (``args.bag``); its label and metrics (plots written with ``--plots``)."""
    from ...kinematics.robot import Robot
    from ...viz.plots import plot_files
    from ..outputs import writing
    from ..preflight import OUT_FOLDER, bag_input, file_input, files_in, preflight
    truth = _truth_of(args, args.bag)
    name = args.name or Path(os.path.abspath(args.bag)).name
    plots = files_in(args.plots, plot_files(name), "--plots") if args.plots is not None else []
    outs = preflight([bag_input(args.bag, "estimate bag"), bag_input(truth, "truth bag"),
                      file_input(args.robot, "robot description")], plots, args.force)
    robot = Robot.from_yaml(args.robot) if args.robot else None
    args.written_plots = []
    with outs, writing():
        ev = evaluate_bags(args.bag, truth, robot, args.propagation)
        if plots:
            from ...viz.plots import plot
            folder = outs.staged(plots[0].path)
            plot(ev, folder if plots[0].kind == OUT_FOLDER else folder.parent, name)
            args.written_plots = [args.plots / f for f in plot_files(name)]
        outs.commit()
    return name, ev


def print_one(args: argparse.Namespace, report: tuple[str, Evaluation]) -> None:
    """The single-bag output: the metrics table (or JSON) and the plots written."""
    name, ev = report
    print(ev.to_json() if args.json else ev.table(name))
    if not args.json:
        for p in getattr(args, "written_plots", []):
            print(f"  wrote {p}")


def summary_row(report: tuple[str, Evaluation]) -> dict[str, str]:
    """This command's row of the multi-bag table (``json`` holds every metric for ``--json``)."""
    _, ev = report
    return {"estimates": str(ev.estimates), "tip RMS [mm]": f"{ev.tip_position.rms:.2f}",
            "tip max [mm]": f"{ev.tip_position.max:.2f}", "orientation RMS [deg]": f"{ev.tip_orientation.rms:.2f}",
            "tip NEES (3 dof)": f"{ev.nees_position:.2f}", "2-sigma coverage": f"{100 * ev.coverage_tip_2sigma:.0f}%",
            **({"smoothed tip RMS [mm]": f"{ev.smoothed.tip_position.rms:.2f}"} if ev.smoothed is not None else {}),
            "json": json.dumps(json.loads(ev.to_json()))}
