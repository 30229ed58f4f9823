"""``iscr-fusion smooth``: the factor-graph smoother (gtsam) over a whole recording."""

from __future__ import annotations

import argparse
from typing import Any

from ...conventions import SMOOTHER_MAX_ITERATIONS
from .. import arguments
from ..options import OutputOptions, count, positive

MAX_ITERATIONS = 1000
"""Largest ``--max-iterations``."""


def register(sub: Any) -> None:
    p = sub.add_parser("smooth", help="offline factor-graph smoothing (gtsam) of a whole recording",
                       description="Builds a factor graph (one state per strings message; string, tendon and "
                                   "encoder factors; process factors), optimises it and writes means with "
                                   "marginal covariances, propagated to the tip and backbone.")
    arguments.estimator(p)
    p.add_argument("--robust", choices=["huber", "cauchy"], default=None,
                   help="robust measurement noise; cauchy rejects glitches, huber only bounds their pull")
    p.add_argument("--window", type=positive(float, 1e6), default=None, metavar="S",
                   help="fixed-lag smoothing with an S-second window (gtsam IncrementalFixedLagSmoother)")
    p.add_argument("--max-iterations", type=count(1, MAX_ITERATIONS), default=SMOOTHER_MAX_ITERATIONS,
                   help=f"Gauss-Newton iterations (default {SMOOTHER_MAX_ITERATIONS})")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..common import finish, gtsam_errors, read_input
    opts = OutputOptions.from_args(args)
    robot, rec = read_input(args, opts)  # the pre-flight first: a refused run ends before the imports below
    from ...estimation.smoother import Smoother
    from ..progress import Progress
    sm = Smoother(robot, motion=args.motion, tendon_bias=args.tendon_bias, robust=args.robust,
                  max_iterations=args.max_iterations)
    with Progress("smooth", quiet=opts.quiet, unit="step") as bar, gtsam_errors():
        res = (sm.smooth_incremental(rec.measurements, args.window, bar.callback) if args.window
               else sm.smooth(rec.measurements, bar.callback))
    return finish(opts, robot, rec, res)
