"""``iscr-fusion smooth``: the factor-graph smoother (gtsam) over a whole recording.

The batch smoother holds the recording; ``--window S`` (fixed lag) reads, smooths and writes
in one pass.  Several recordings: ``smooth BAG... --out-dir D --jobs N``.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from ...conventions import SMOOTHER_MAX_ITERATIONS
from .. import arguments
from ..options import OutputOptions, positive

if TYPE_CHECKING:
    from ..common import RunReport


def register(sub: Any) -> None:
    p = sub.add_parser("smooth", help="offline factor-graph smoothing (gtsam) of a whole recording",
                       description="Builds a factor graph (one state per strings message; string, tendon and "
                                   "encoder factors; process factors), optimises it and writes means with "
                                   "marginal covariances, propagated to the tip and backbone. Several BAGs with "
                                   "--out-dir D run in parallel with --jobs N.")
    arguments.estimator(p)
    p.add_argument("--robust", choices=["huber", "cauchy"], default=None,
                   help="robust measurement noise; cauchy rejects glitches, huber only bounds their pull")
    p.add_argument("--window", type=positive(), default=None, metavar="S",
                   help="fixed-lag smoothing with an S-second window (gtsam IncrementalFixedLagSmoother), "
                        "read and written in one pass")
    p.add_argument("--max-iterations", type=int, default=SMOOTHER_MAX_ITERATIONS,
                   help=f"Gauss-Newton iterations (default {SMOOTHER_MAX_ITERATIONS})")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..batch import run_batch
    return run_batch("smooth", args, run_one)


def run_one(args: argparse.Namespace) -> RunReport:
    """Smooth one recording (``args.bag``) into ``args.out``."""
    from ...estimation.smoother import Smoother
    from ...estimation.types import RunResult
    from ..common import RunReport, finish_report, open_stream, prepare, read_input, write_stream
    from ..progress import Progress
    opts = OutputOptions.from_args(args)
    if args.window and not opts.viewer:
        robot, custom = prepare(args, opts)
        sm = Smoother(robot, motion=args.motion, tendon_bias=args.tendon_bias, robust=args.robust,
                      max_iterations=args.max_iterations)
        res = RunResult(f"fixed-lag smoother ({args.window:g} s)", [], [], [], sm.layout.n_q, sm.layout.names)
        with Progress("smooth", quiet=opts.quiet, unit="state") as bar, open_stream(args, robot, custom) as stream:
            n = write_stream(opts, robot, stream, sm.smooth_stream(stream, args.window, res, bar.callback),
                             sm.layout.n_q)
        return RunReport(res, stream, n if opts.out is not None else None)
    robot, rec = read_input(args, opts)
    sm = Smoother(robot, motion=args.motion, tendon_bias=args.tendon_bias, robust=args.robust,
                  max_iterations=args.max_iterations)
    with Progress("smooth", quiet=opts.quiet, unit="step") as bar:
        res = (sm.smooth_incremental(rec.measurements, args.window, bar.callback) if args.window
               else sm.smooth(rec.measurements, bar.callback))
    return finish_report(opts, robot, rec, res)


def summary_row(report: RunReport) -> dict[str, str]:
    """This command's row of the multi-recording table."""
    from ..batch import estimator_row
    return estimator_row(report)
