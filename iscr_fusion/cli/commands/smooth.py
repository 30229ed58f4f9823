"""``iscr-fusion smooth``: the factor-graph smoother (gtsam) over a whole recording.

The batch smoother holds the recording; ``--window S`` (fixed lag) reads, smooths and writes
in one pass.  Several recordings: ``smooth BAG... --out-dir D --jobs N``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...conventions import DEFAULT_GATE, SMOOTHER_MAX_ITERATIONS
from .. import arguments
from ..options import (
    ROBUST_CHOICES,
    ModelOptions,
    Motion,
    OutputOptions,
    RecordingOptions,
    RobustLoss,
    count,
    optional_one_of,
    positive,
)
from ..tuning import add_tune_flag

if TYPE_CHECKING:
    from ...estimation.smoother import Smoother
    from ...kinematics.robot import Robot
    from ..common import RunReport

MAX_ITERATIONS = 1000
"""Largest ``--max-iterations``."""


def register(sub: Any) -> None:
    p = sub.add_parser("smooth", help="offline factor-graph smoothing (gtsam) of a whole recording",
                       description="Builds a factor graph (one state per strings message; string, tendon and "
                                   "encoder factors; process factors), optimises it and writes means with "
                                   "marginal covariances, propagated to the tip and backbone. Several BAGs with "
                                   "--out-dir D run in parallel with --jobs N.")
    arguments.estimator(p)
    p.add_argument("--robust", choices=list(ROBUST_CHOICES), default=None,
                   help="robust measurement noise; cauchy rejects glitches, huber only bounds their pull")
    p.add_argument("--window", type=positive(float, 1e6), default=None, metavar="S",
                   help="fixed-lag smoothing with an S-second window (gtsam IncrementalFixedLagSmoother), "
                        "read and written in one pass")
    p.add_argument("--max-iterations", type=count(1, MAX_ITERATIONS), default=SMOOTHER_MAX_ITERATIONS,
                   help=f"Gauss-Newton iterations (default {SMOOTHER_MAX_ITERATIONS})")
    add_tune_flag(p)
    p.set_defaults(func=run)


@dataclass(frozen=True)
class SmoothOptions:
    """``smooth`` of a recording: what it reads and writes, the model, the robust loss (None:
    Gaussian), the fixed-lag window [s] (None: the whole recording) and the Gauss-Newton iterations."""

    recording: RecordingOptions
    output: OutputOptions
    model: ModelOptions
    robust: RobustLoss | None
    window_s: float | None
    max_iterations: int

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SmoothOptions:
        """The options of every recording of the command line (:meth:`for_input` picks one)."""
        return cls(RecordingOptions.from_args(args), OutputOptions.from_args(args), ModelOptions.from_args(args),
                   optional_one_of(args.robust, ROBUST_CHOICES, "--robust"), args.window, int(args.max_iterations))

    def for_input(self, bag: Path, out: Path | None, one: bool) -> SmoothOptions:
        """These options for the recording ``bag`` written to ``out`` (``one``: the only input)."""
        return replace(self, recording=self.recording.of(bag), output=self.output if one else
                       self.output.elsewhere(out))

    def smoother(self, robot: Robot, motion: Motion) -> Smoother:
        """The :class:`~iscr_fusion.estimation.smoother.Smoother` of these options for ``robot``."""
        from ...estimation.smoother import Smoother
        return Smoother(robot, motion=motion, tendon_bias=self.model.tendon_bias, robust=self.robust,
                        max_iterations=self.max_iterations)


def run(args: argparse.Namespace) -> int:
    from ..batch import BatchOptions, run_batch
    from ..common import print_report
    opts = SmoothOptions.from_args(args)
    return run_batch("smooth", BatchOptions.from_args(args, opts.recording.shared_inputs()), opts.for_input,
                     run_one, print_report)



def run_one(opts: SmoothOptions) -> RunReport:
    """Smooth one recording into ``--out``."""
    from ..common import prepare
    rec_opts, out, model = opts.recording, opts.output, opts.model
    prepared = prepare(rec_opts, out)  # the pre-flight first: a refused run ends before the imports below
    from ...estimation.types import RunResult
    from ...io.journal import is_journal
    from ..common import RunReport, checked, finish_report, gtsam_errors, open_stream, read_prepared, write_stream
    from ..progress import Progress
    from ..tuning import WeakWatch, motion_of, tuned_for_estimator, weak_info
    robot = prepared.robot
    motion = motion_of(model.motion, robot)
    if opts.window_s and not out.viewer and not model.tune and not is_journal(rec_opts.path):
        sm = opts.smoother(robot, motion)
        res = RunResult(f"fixed-lag smoother ({opts.window_s:g} s)", [], [], [], sm.layout.n_q, sm.layout.names)
        watch = WeakWatch(robot)
        with Progress("smooth", quiet=out.quiet, unit="state") as bar, open_stream(rec_opts, prepared) as stream, \
                gtsam_errors():
            ests = sm.smooth_stream(watch.measurements(checked(robot, stream)), opts.window_s, res, bar.callback)
            n = write_stream(out, prepared.outputs, robot, stream, watch.estimates(ests), sm.layout)
        res.info.update(watch.info())
        if n:
            res.info["tip and backbone covariance"] = f"{out.propagation} propagation"
        return RunReport(res, stream, n if out.out is not None else None)
    rec = read_prepared(rec_opts, prepared, truth=out.viewer)
    noise: dict[str, object] = {}
    if model.tune:
        tuned = tuned_for_estimator(model, robot, rec, DEFAULT_GATE, out.quiet)
        robot, motion, noise = tuned.robot, tuned.motion, tuned.info
    sm = opts.smoother(robot, motion)
    with Progress("smooth", quiet=out.quiet, unit="step") as bar, gtsam_errors():
        res = (sm.smooth_incremental(rec.measurements, opts.window_s, bar.callback) if opts.window_s
               else sm.smooth(rec.measurements, bar.callback))
    res.info.update(noise)
    res.info.update(weak_info(robot, rec.measurements, res))
    return finish_report(out, prepared.outputs, robot, rec, res)


def summary_row(report: RunReport) -> dict[str, str]:
    """This command's row of the multi-recording table."""
    from ..batch import estimator_row
    return estimator_row(report)
