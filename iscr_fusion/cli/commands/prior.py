"""``iscr-fusion prior``: a mechanics prior over the modal coefficients from the robot's Cosserat rod."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ...parallel import IN_PROCESS, Engine
from .. import arguments
from ..batch import cluster_argument, engine_of
from ..options import count, seed

MAX_SAMPLES = 100_000
"""Largest ``--samples``."""
MAX_JOBS = 256
"""Largest ``--jobs``."""
MAX_MODES = 12
"""Largest Chebyshev order per component of ``--modes``."""


@dataclass(frozen=True)
class PriorOptions:
    """The typed flags of ``iscr-fusion prior``."""

    robot: Path
    out: Path
    loads: Path | None
    samples: int
    seed: int
    jobs: int
    modes: tuple[tuple[int, int, int], ...] | None
    force: bool
    quiet: bool
    json: bool
    engine: Engine = IN_PROCESS

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> PriorOptions:
        """The options of a parsed command line (``PriorError`` for a malformed ``--modes``)."""
        return cls(arguments.robot_path(args.robot), Path(args.out), args.loads, args.samples, args.seed, args.jobs,
                   _modes(args.modes), args.force, args.quiet, args.json, engine_of(args))


def _modes(text: str | None) -> tuple[tuple[int, int, int], ...] | None:
    """``--modes 6,6,3[;5,5,3]``: one basis for every segment, or one per segment (``;``)."""
    from ...simulation.prior import PriorError
    if text is None:
        return None
    out = []
    for part in text.split(";"):
        try:
            m = tuple(int(v) for v in part.split(","))
        except ValueError:
            raise PriorError(f"--modes: not integers: {part!r} (e.g. 6,6,3)") from None
        if len(m) != 3 or not all(0 <= v <= MAX_MODES for v in m) or sum(m) == 0:
            raise PriorError(f"--modes: three orders from 0 to {MAX_MODES}, not all 0, per segment; got {part!r}")
        out.append((m[0], m[1], m[2]))
    return tuple(out)


def register(sub: Any) -> None:
    p = sub.add_parser("prior", help="learn a mechanics prior over the modal coefficients from the robot's "
                                     "Cosserat rod under a load envelope",
                       description="Simulates the robot's Cosserat rod (the description's stiffness) under random "
                                   "loads of an envelope (tip forces and moments, distributed loads, point forces "
                                   "at any arc length, tendon tensions), fits every shape with a richer modal "
                                   "basis (torsion included) and writes the description with a prior: section "
                                   "(mean, full covariance across segments, model discrepancy) and the segments' "
                                   "modes set to that basis; every other line as in the input (docs/prior.md).")
    arguments.robot(p)
    p.add_argument("--out", required=True, type=Path, metavar="R_prior.yaml", help="the description with the prior")
    p.add_argument("--loads", type=Path, default=None, metavar="LOADS.yaml",
                   help="the load envelope (docs/prior.md; default: loads that deflect the tip by up to half "
                        "the robot's length in any direction)")
    p.add_argument("--samples", type=count(10, MAX_SAMPLES), default=200, metavar="N",
                   help="simulated rods (default 200; the Monte-Carlo error is reported)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the loads (default 0); the prior is the same "
                                                        "for any --jobs")
    p.add_argument("--jobs", type=count(1, MAX_JOBS), default=1, metavar="N",
                   help="solve the rods N at a time on a local Dask cluster (default 1: in this process)")
    cluster_argument(p)
    p.add_argument("--modes", default=None, metavar="NX,NY,NZ[;...]",
                   help="the prior's basis for every segment, or one per segment separated by ';' "
                        "(default: each segment's modes plus 3,3,2)")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar or report")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np
    import yaml

    from ...io.descriptions import check_output, write_prior
    from ...kinematics.robot import Robot
    from ...safeio import read_text
    from ...simulation.prior import Envelope, PriorError, learn_prior
    from ..preflight import file_input, preflight
    from ..progress import Progress

    opts = PriorOptions.from_args(args)
    preflight([file_input(opts.robot, "robot description"), file_input(opts.loads, "load envelope")], [])
    check_output(opts.robot, opts.out, opts.force)
    robot = Robot.from_yaml(opts.robot)
    env = Envelope()
    if opts.loads is not None:
        try:
            doc = yaml.safe_load(read_text(opts.loads, "load envelope", PriorError))
        except yaml.YAMLError as exc:
            raise PriorError(f"{opts.loads}: not valid YAML ({str(exc).splitlines()[0]})") from None
        env = Envelope.from_mapping(doc, str(opts.loads))
    modes = None
    if opts.modes is not None:
        modes = list(opts.modes) * len(robot.segments) if len(opts.modes) == 1 else list(opts.modes)
        if len(modes) != len(robot.segments):
            raise PriorError(f"--modes: one basis, or one per segment ({len(robot.segments)}), got {len(opts.modes)}")
    t0 = time.perf_counter()
    with Progress("prior", total=opts.samples, quiet=opts.quiet or opts.json, unit="rod") as bar:
        pr = learn_prior(robot, env, opts.samples, opts.seed, modes, opts.jobs, bar.callback,
                         opts.engine if opts.engine.distributed else None)
    elapsed = time.perf_counter() - t0
    section = pr.to_section()
    header = (f"Mechanics prior by `iscr-fusion prior --robot {opts.robot} --samples {opts.samples} --seed "
              f"{opts.seed}{' --loads ' + str(opts.loads) if opts.loads else ''}`: {pr.samples} Cosserat rods "
              f"({pr.dropped} dropped),\nMonte-Carlo error of the covariance {100 * pr.mc_cov_rel_error:.1f}% "
              f"(Frobenius), of the prior's tip std {100 * pr.mc_tip_std_rel_error:.1f}% (bootstrap).")
    write_prior(opts.robot, opts.out, section, force=opts.force, header=header)
    tip_sd = np.sqrt(np.diag(pr.tip_discrepancy))
    report = {"robot": robot.name, "out": str(opts.out), "samples": pr.samples, "dropped": pr.dropped,
              "seed": opts.seed, "modes": {k: list(v) for k, v in pr.modes.items()},
              "deflection_reached": {"median": pr.deflection_reached[0], "p90": pr.deflection_reached[1],
                                     "max": pr.deflection_reached[2]},
              "mc_error": section["mc_error"], "coefficient_std": np.sqrt(np.diag(pr.cov)).tolist(),
              "tip_discrepancy_std": tip_sd.tolist(), "elapsed_s": elapsed}
    if opts.json:
        print(json.dumps(report, indent=2))
    elif not opts.quiet:
        print(f"prior of {robot.name!r}: {pr.samples} Cosserat rods ({pr.dropped} dropped, seed {opts.seed}) in "
              f"{elapsed:.1f} s; basis " + ", ".join(f"{k} {list(v)}" for k, v in pr.modes.items()))
        print(f"  lateral tip deflection reached / robot length: median {pr.deflection_reached[0]:.2f}, "
              f"90% {pr.deflection_reached[1]:.2f}, max {pr.deflection_reached[2]:.2f} (envelope {env.deflection:g})")
        print(f"  Monte-Carlo error (bootstrap): covariance {100 * pr.mc_cov_rel_error:.1f}% (Frobenius), "
              f"prior tip std {100 * pr.mc_tip_std_rel_error:.1f}%")
        print(f"  model discrepancy at the tip (std): position {1e3 * tip_sd[:3].max():.3f} mm, rotation "
              f"{1e3 * tip_sd[3:].max():.2f} mrad (largest axis)")
        print(f"wrote {opts.out}")
    return 0
