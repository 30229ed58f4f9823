"""``iscr-fusion track``: the online EKF over a recording, or over live UDP sensor packets."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ...conventions import DEFAULT_GATE
from ...errors import IscrFusionError
from .. import arguments
from ..common import finish, read_input
from ..options import OutputOptions, probability
from ..tuning import add_tune_flag, motion_of, tuned_for_estimator, weak_info


def register(sub: Any) -> None:
    p = sub.add_parser("track", help="online EKF over a recording (or live UDP input); writes an estimate bag",
                       description="Causal EKF tracking (filterpy) of the joint angles and modal coefficients, "
                                   "with chi-square gating per sensor group. Replays BAG, or listens for the "
                                   "robot's UDP sensor packets with --udp (format: datasets/README.md).")
    arguments.estimator(p, bag_required=False)
    p.add_argument("--gate", type=probability, default=DEFAULT_GATE, metavar="P",
                   help=f"chi-square gate probability per sensor group (default {DEFAULT_GATE})")
    p.add_argument("--no-gating", action="store_true", help="accept every reading")
    p.add_argument("--iterations", type=int, default=1, help="IEKF iterations per update (default 1: EKF)")
    p.add_argument("--udp", default=None, metavar="HOST:PORT", help="listen for live UDP sensor packets")
    p.add_argument("--max-packets", type=int, default=None, help="with --udp: stop after this many packets")
    p.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                   help="with --udp: stop when no packet arrived for S seconds")
    p.add_argument("--adaptive", action="store_true",
                   help="adapt the process noise to the recent innovations (covariance matching, bounded)")
    add_tune_flag(p)
    p.set_defaults(func=run)


def _gate(args: argparse.Namespace) -> float | None:
    return None if args.no_gating else float(args.gate)


def run(args: argparse.Namespace) -> int:
    opts = OutputOptions.from_args(args)
    if args.udp:
        return run_live(args, opts)
    if args.bag is None:
        raise IscrFusionError("track needs a BAG or --udp HOST:PORT")
    from ...estimation.replay import run_tracker
    from ..progress import Progress
    robot, rec = read_input(args, opts)
    noise: dict[str, object] = {}
    if args.tune:
        robot, args.motion, noise = tuned_for_estimator(args, robot, rec, _gate(args))
    with Progress("track", quiet=opts.quiet, unit="msg") as bar:
        res = run_tracker(robot, rec.measurements, motion=motion_of(args, robot), gate=_gate(args),
                          iterations=args.iterations, tendon_bias=args.tendon_bias, progress=bar.callback,
                          adaptive=args.adaptive)
    res.info.update(noise)
    res.info.update(weak_info(robot, rec.measurements, res))
    return finish(opts, robot, rec, res)


def run_live(args: argparse.Namespace, opts: OutputOptions) -> int:
    """``track --udp``: receive, track, then write the outputs (the viewer is fed as packets arrive)."""
    from ...io.udp import LiveReceiver, parse_host_port
    from ...kinematics.robot import Robot
    robot = Robot.from_yaml(args.robot)
    opts.check()
    if args.tune:
        raise IscrFusionError("--tune needs a recording (tune with iscr-fusion tune, then track --udp)")
    args.motion = motion_of(args, robot)
    host, port = parse_host_port(args.udp)
    viewer = None
    if opts.viewer:
        from ...viz.rerun_log import LiveViewer
        viewer = LiveViewer(robot, rrd=opts.rrd, spawn=opts.spawn, connect=opts.connect, sigma=opts.sigma,
                            points_per_segment=opts.points_per_segment)
    rx = LiveReceiver(robot, host, port, args.motion, _gate(args), args.iterations, args.tendon_bias,
                      on_estimate=viewer.log if viewer else None,
                      on_status=None if opts.quiet else lambda line: print(f"  live: {line}", file=sys.stderr,
                                                                          flush=True),
                      adaptive=args.adaptive)
    if not opts.quiet:
        sys.stderr.write(f"listening on {host}:{rx.port} (Ctrl-C to stop)\n")
        sys.stderr.flush()
    res = rx.run(args.max_packets, args.idle_timeout)
    if viewer is not None:
        viewer.close()  # the viewer was fed live: finish only writes the bag and the summary
    return finish(opts, robot, rx.recording, res, log_viewer=False)
