"""``iscr-fusion static``: the per-sample static solve (the seed's baseline) over a recording."""

from __future__ import annotations

import argparse
from typing import Any

from .. import arguments
from ..options import OutputOptions


def register(sub: Any) -> None:
    p = sub.add_parser("static", help="the per-sample static solve (the seed's baseline) over a recording",
                       description="Solves l(c) = l* per strings message (Gauss-Newton with the prior, the "
                                   "nearest encoder and tendon readings); no motion model.")
    arguments.estimator(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..common import finish, read_input
    opts = OutputOptions.from_args(args)
    robot, rec = read_input(args, opts)  # the pre-flight first: a refused run ends before the imports below
    from ...estimation.replay import run_static
    from ..progress import Progress
    with Progress("static", quiet=opts.quiet, unit="msg") as bar:
        res = run_static(robot, rec.measurements, progress=bar.callback)
    return finish(opts, robot, rec, res)
