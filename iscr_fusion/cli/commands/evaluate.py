"""``iscr-fusion evaluate``: tip and backbone error, NEES and coverage of an estimate bag.

Several estimate bags (``evaluate EST1 EST2 ... --truth TRUTH [TRUTH2 ...] --jobs N``) are
evaluated in parallel processes into one table: against one truth bag for all of them (e.g.
the EKF, the smoother and the static solve of one recording), or one truth bag each, in order.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...conventions import EST_TIP, SMOOTHED_TOPICS
from ...errors import IscrFusionError
from ..options import PROPAGATION_CHOICES, Propagation, one_of
from ..preflight import file_input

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
    p.add_argument("--propagation", choices=list(PROPAGATION_CHOICES), default="linear",
                   help="how the backbone covariances are recomputed from the state (with --robot; default linear)")
    add_arguments(p, outputs=False)
    p.set_defaults(func=run)


def plot_name(text: str) -> str:
    """An argparse type: a label usable in file names (no '/', printable, at most 100 characters)."""
    if not text or "/" in text or "\0" in text or not text.isprintable() or len(text) > 100 or text in (".", ".."):
        raise argparse.ArgumentTypeError(f"must be a printable label without '/' of at most 100 characters, "
                                         f"got {text!r}")
    return text


MIN_TRUTH_COVERAGE = 0.9
"""Fraction of an estimate bag's estimates the truth must share a stamp with, else a warning."""


def evaluate_bags(est_bag: Path, truth_bag: Path | None = None, robot: Robot | None = None,
                  propagation: Propagation = "linear") -> Evaluation:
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
    total = len(track.t_ns)
    if ev.estimates < MIN_TRUTH_COVERAGE * total:
        from ...safeio import warn
        warn(f"{est_bag}: the truth covers only {ev.estimates} of its {total} estimates "
             f"({100 * ev.estimates / total:.0f}%, fewer than {100 * MIN_TRUTH_COVERAGE:.0f}%): the metrics are of "
             "those alone; is it the truth of this recording?")
    if SMOOTHED_TOPICS[EST_TIP] in track.topics:
        lagged = read_estimates(est_bag, smoothed=True)
        if len(lagged.t_ns):
            ev.smoothed = evaluate_track(lagged, truth_tip, truth_bb, robot, n_seg, propagation)
    return ev


@dataclass(frozen=True)
class EvaluateOptions:
    """``evaluate``: the estimate bags, their truth bags (none: each estimate bag's own truth
    topics; one: for all; else one per estimate bag, in order), the robot description (for
    backbone coverage), ``--json``, the plot folder, the label, ``--force`` and how backbone
    covariances are recomputed."""

    est_bags: tuple[Path, ...]
    truths: tuple[Path, ...]
    robot: Path | None
    json: bool
    plots: Path | None
    name: str | None
    force: bool
    propagation: Propagation

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> EvaluateOptions:
        """From the parsed arguments (refused: a count of truth bags that is neither one nor one
        per estimate bag; ``--name`` with several estimate bags)."""
        opts = cls(tuple(args.est_bags), tuple(args.truth or ()), args.robot, bool(args.json), args.plots, args.name,
                   bool(args.force), one_of(args.propagation, PROPAGATION_CHOICES, "--propagation"))
        if len(opts.truths) not in (0, 1, len(opts.est_bags)):
            raise IscrFusionError(f"give one --truth bag, or one per estimate bag ({len(opts.est_bags)}), "
                                  f"not {len(opts.truths)}")
        if opts.name is not None and len(opts.est_bags) > 1:
            raise IscrFusionError("--name labels one estimate bag (several are labelled by their names)")
        return opts

    def truth_of(self, bag: Path) -> Path | None:
        """The truth bag of the estimate bag ``bag``."""
        if len(self.truths) <= 1:
            return self.truths[0] if self.truths else None
        return dict(zip(map(str, self.est_bags), self.truths))[str(bag)]

    def for_input(self, bag: Path, out: Path | None, one: bool) -> EvaluateOne:
        """The options of the estimate bag ``bag`` (``out``: unused, evaluate writes no bag;
        ``one``: the only input)."""
        return EvaluateOne(bag, self.truth_of(bag), self)


@dataclass(frozen=True)
class EvaluateOne:
    """``evaluate`` of one estimate bag ``est_bag`` against ``truth`` (None: its own truth topics)."""

    est_bag: Path
    truth: Path | None
    common: EvaluateOptions

    @property
    def label(self) -> str:
        """``--name``, else the estimate bag's name."""
        return self.common.name or Path(os.path.abspath(self.est_bag)).name


@dataclass(frozen=True)
class EvaluateReport:
    """What evaluating one estimate bag gives: its label, the metrics and the plot files written."""

    name: str
    evaluation: Evaluation
    plots: tuple[Path, ...] = ()


def run(args: argparse.Namespace) -> int:
    from ..batch import BatchOptions, run_batch
    opts = EvaluateOptions.from_args(args)
    robot = file_input(opts.robot, "robot description")
    batch = BatchOptions.from_args(args, (robot,) if robot is not None else (), bags=opts.est_bags)
    return run_batch("evaluate", batch, opts.for_input, run_one, print_one, as_json=opts.json)


def run_one(one: EvaluateOne) -> EvaluateReport:
    """Evaluate one estimate bag; its label, metrics and the plots written (with ``--plots``)."""
    from ...kinematics.robot import Robot
    from ...viz.plots import plot_files
    from ..outputs import writing
    from ..preflight import OUT_FOLDER, bag_input, files_in, preflight
    opts, name = one.common, one.label
    plots = files_in(opts.plots, plot_files(name), "--plots") if opts.plots is not None else []
    outs = preflight([bag_input(one.est_bag, "estimate bag"), bag_input(one.truth, "truth bag"),
                      file_input(opts.robot, "robot description")], plots, opts.force)
    robot = Robot.from_yaml(opts.robot) if opts.robot else None
    written: tuple[Path, ...] = ()
    with outs, writing():
        ev = evaluate_bags(one.est_bag, one.truth, robot, opts.propagation)
        if opts.plots is not None and plots:
            from ...viz.plots import plot
            folder = outs.staged(plots[0].path)
            plot(ev, folder if plots[0].kind == OUT_FOLDER else folder.parent, name,
                 robot.base_frame if robot is not None else None)
            written = tuple(opts.plots / f for f in plot_files(name))
        outs.commit()
    return EvaluateReport(name, ev, written)


def print_one(one: EvaluateOne, report: EvaluateReport) -> None:
    """The single-bag output: the metrics table (or JSON) and the plots written."""
    ev = report.evaluation
    print(ev.to_json() if one.common.json else ev.table(report.name))
    if not one.common.json:
        for p in report.plots:
            print(f"  wrote {p}")


def summary_row(report: EvaluateReport) -> dict[str, str]:
    """This command's row of the multi-bag table (``json`` holds every metric for ``--json``)."""
    ev = report.evaluation
    return {"estimates": str(ev.estimates), "tip RMS [mm]": f"{ev.tip_position.rms:.2f}",
            "tip max [mm]": f"{ev.tip_position.max:.2f}", "orientation RMS [deg]": f"{ev.tip_orientation.rms:.2f}",
            "tip NEES (3 dof)": f"{ev.nees_position:.2f}", "2-sigma coverage": f"{100 * ev.coverage_tip_2sigma:.0f}%",
            **({"smoothed tip RMS [mm]": f"{ev.smoothed.tip_position.rms:.2f}"} if ev.smoothed is not None else {}),
            "json": json.dumps(json.loads(ev.to_json()))}
