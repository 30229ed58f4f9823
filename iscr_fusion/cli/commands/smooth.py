"""``iscr-fusion smooth``: the factor-graph smoother (gtsam) over a whole recording.

The batch smoother holds the recording; ``--window S`` (fixed lag) reads, smooths and writes
in one pass.  Several recordings: ``smooth BAG... --out-dir D --jobs N``.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from ...conventions import DEFAULT_GATE, SMOOTHER_MAX_ITERATIONS
from .. import arguments
from ..options import OutputOptions, count, positive
from ..tuning import add_tune_flag

if TYPE_CHECKING:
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
    p.add_argument("--robust", choices=["huber", "cauchy"], default=None,
                   help="robust measurement noise; cauchy rejects glitches, huber only bounds their pull")
    p.add_argument("--window", type=positive(float, 1e6), default=None, metavar="S",
                   help="fixed-lag smoothing with an S-second window (gtsam IncrementalFixedLagSmoother), "
                        "read and written in one pass")
    p.add_argument("--max-iterations", type=count(1, MAX_ITERATIONS), default=SMOOTHER_MAX_ITERATIONS,
                   help=f"Gauss-Newton iterations (default {SMOOTHER_MAX_ITERATIONS})")
    add_tune_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..batch import run_batch
    return run_batch("smooth", args, run_one)


def run_one(args: argparse.Namespace) -> RunReport:
    """Smooth one recording (``args.bag``) into ``args.out``."""
    from ..common import prepare
    opts = OutputOptions.from_args(args)
    robot, custom = prepare(args, opts)  # the pre-flight first: a refused run ends before the imports below
    from ...estimation.smoother import Smoother
    from ...estimation.types import RunResult
    from ...io.journal import is_journal
    from ..common import RunReport, checked, finish_report, gtsam_errors, open_stream, read_prepared, write_stream
    from ..progress import Progress
    from ..tuning import WeakWatch, motion_of, tuned_for_estimator, weak_info
    if args.window and not opts.viewer and not args.tune and not is_journal(args.bag):
        sm = Smoother(robot, motion=motion_of(args, robot), tendon_bias=args.tendon_bias, robust=args.robust,
                      max_iterations=args.max_iterations)
        res = RunResult(f"fixed-lag smoother ({args.window:g} s)", [], [], [], sm.layout.n_q, sm.layout.names)
        watch = WeakWatch(robot)
        with Progress("smooth", quiet=opts.quiet, unit="state") as bar, open_stream(args, robot, custom) as stream, \
                gtsam_errors():
            ests = sm.smooth_stream(watch.measurements(checked(robot, stream)), args.window, res, bar.callback)
            n = write_stream(opts, robot, stream, watch.estimates(ests), sm.layout.n_q, names=sm.layout.names)
        res.info.update(watch.info())
        if n:
            res.info["tip and backbone covariance"] = f"{opts.propagation} propagation"
        return RunReport(res, stream, n if opts.out is not None else None)
    rec = read_prepared(args, opts, robot, custom)
    noise: dict[str, object] = {}
    if args.tune:
        robot, args.motion, noise = tuned_for_estimator(args, robot, rec, DEFAULT_GATE)
    sm = Smoother(robot, motion=motion_of(args, robot), tendon_bias=args.tendon_bias, robust=args.robust,
                  max_iterations=args.max_iterations)
    with Progress("smooth", quiet=opts.quiet, unit="step") as bar, gtsam_errors():
        res = (sm.smooth_incremental(rec.measurements, args.window, bar.callback) if args.window
               else sm.smooth(rec.measurements, bar.callback))
    res.info.update(noise)
    res.info.update(weak_info(robot, rec.measurements, res))
    return finish_report(opts, robot, rec, res)


def summary_row(report: RunReport) -> dict[str, str]:
    """This command's row of the multi-recording table."""
    from ..batch import estimator_row
    return estimator_row(report)
