"""``iscr-fusion demo``: simulate, track, smooth, static-solve and evaluate on the default robot."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .. import arguments
from ..options import positive, seed


def register(sub: Any) -> None:
    p = sub.add_parser("demo", help="simulate, track, smooth, static-solve and evaluate on the default robot",
                       description="Simulates a Cosserat-truth recording with a tip load that comes and goes, "
                                   "runs the EKF, the smoother and the per-sample static solve, evaluates all "
                                   "three and writes bags, .rrd files, PNG plots and summary.md.")
    p.add_argument("--out", type=Path, default=Path("demo_output"), help="output folder (default demo_output)")
    arguments.robot(p, required=False)
    p.add_argument("--duration", type=positive(float, 3600.0), default=20.0, metavar="S")
    p.add_argument("--rate", type=positive(float, 1000.0), default=50.0, metavar="HZ")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..demo import DemoOptions, run_demo
    return run_demo(DemoOptions(Path(args.out), arguments.robot_path(args.robot), float(args.duration),
                                float(args.rate), int(args.seed), bool(args.quiet)))
