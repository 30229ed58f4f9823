"""``iscr-fusion static``: the per-sample static solve (the seed's baseline) over a recording."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from .. import arguments
from ..options import OutputOptions

if TYPE_CHECKING:
    from ..common import RunReport


def register(sub: Any) -> None:
    p = sub.add_parser("static", help="the per-sample static solve (the seed's baseline) over a recording",
                       description="Solves l(c) = l* per strings message (Gauss-Newton with the prior, the "
                                   "nearest encoder and tendon readings); no motion model.")
    arguments.estimator(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..batch import run_batch
    return run_batch("static", args, run_one)


def run_one(args: argparse.Namespace) -> RunReport:
    """Solve one recording (``args.bag``) into ``args.out``."""
    from ..common import finish_report, read_input
    opts = OutputOptions.from_args(args)
    robot, rec = read_input(args, opts)  # the pre-flight first: a refused run ends before the imports below
    from ...estimation.replay import run_static
    from ..progress import Progress
    with Progress("static", quiet=opts.quiet, unit="msg") as bar:
        res = run_static(robot, rec.measurements, progress=bar.callback)
    return finish_report(opts, robot, rec, res)


def summary_row(report: RunReport) -> dict[str, str]:
    """This command's row of the multi-recording table."""
    from ..batch import estimator_row
    return estimator_row(report)
