"""``iscr-fusion track``: the online EKF over a recording, or over live UDP sensor packets.

A recording is read, tracked, propagated and written in one pass (memory independent of its
length); with a rerun output (``--rrd``, ``--spawn``, ``--connect``) the run is held, as the
viewer's time series need all of it.  Several recordings: ``track BAG... --out-dir D --jobs N``.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any

from ...conventions import DEFAULT_GATE
from ...errors import IscrFusionError
from .. import arguments
from ..options import OutputOptions, probability
from ..tuning import add_tune_flag

if TYPE_CHECKING:
    from ..common import RunReport


def register(sub: Any) -> None:
    p = sub.add_parser("track", help="online EKF over a recording (or live UDP input); writes an estimate bag",
                       description="Causal EKF tracking (filterpy) of the joint angles and modal coefficients, "
                                   "with chi-square gating per sensor group. Replays BAG (read, tracked and "
                                   "written in one pass), or listens for the robot's UDP sensor packets with "
                                   "--udp (format: datasets/README.md). Several BAGs with --out-dir D run in "
                                   "parallel with --jobs N.")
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
    from ..batch import run_batch
    opts = OutputOptions.from_args(args)
    if args.udp:
        if args.bags:
            raise IscrFusionError("give a BAG or --udp HOST:PORT, not both")
        return run_live(args, opts)
    if not args.bags:
        raise IscrFusionError("track needs a BAG or --udp HOST:PORT")
    return run_batch("track", args, run_one)


def run_one(args: argparse.Namespace) -> RunReport:
    """Track one recording (``args.bag``) into ``args.out``: streamed, or held when a viewer draws
    it or ``--tune`` first tunes on it."""
    from ...estimation.replay import run_tracker, track_stream
    from ...estimation.tracker import Tracker
    from ...estimation.types import RunResult
    from ..common import RunReport, finish_report, open_stream, prepare, read_input, write_stream
    from ..progress import Progress
    from ..tuning import WeakWatch, motion_of, tuned_for_estimator, weak_info
    opts = OutputOptions.from_args(args)
    if opts.viewer or args.tune:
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
        return finish_report(opts, robot, rec, res)
    robot, custom = prepare(args, opts)
    tracker = Tracker(robot, motion_of(args, robot), args.tendon_bias, _gate(args), args.iterations,
                      adaptive=args.adaptive)
    res = RunResult("ekf", [], [], [], tracker.layout.n_q, tracker.layout.names)
    watch = WeakWatch(robot)
    with Progress("track", quiet=opts.quiet, unit="msg") as bar, open_stream(args, robot, custom) as stream:
        ests = track_stream(tracker, watch.measurements(stream), res, bar.callback, stream.total)
        n = write_stream(opts, robot, stream, watch.estimates(ests), tracker.layout.n_q)
    if tracker.adaptive is not None:
        res.info["adaptive process noise (last scales)"] = tracker.adaptive.summary()
    res.info.update(watch.info())
    if n:
        res.info["tip and backbone covariance"] = f"{opts.propagation} propagation"
    return RunReport(res, stream, n if opts.out is not None else None)


def run_live(args: argparse.Namespace, opts: OutputOptions) -> int:
    """``track --udp``: receive, track and write in one pass (the viewer is fed as estimates become final)."""
    from ...estimation.replay import track_stream
    from ...estimation.types import RunResult
    from ...io.udp import LiveReceiver, parse_host_port
    from ...kinematics.robot import Robot
    from ..common import RunReport, print_summary, write_stream
    from ..tuning import motion_of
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
                      on_status=None if opts.quiet else lambda line: print(f"  live: {line}", file=sys.stderr,
                                                                          flush=True),
                      adaptive=args.adaptive)
    if not opts.quiet:
        sys.stderr.write(f"listening on {host}:{rx.port} (Ctrl-C to stop)\n")
        sys.stderr.flush()
    tr = rx.tracker
    res = RunResult("ekf (live udp)", [], [], [], tr.layout.n_q, tr.layout.names)

    def shown(ests: Any) -> Any:
        for est in ests:
            if viewer is not None:
                viewer.log(est)
            yield est

    try:
        n = write_stream(opts, robot, rx.recording, shown(track_stream(tr, rx.measurements(args.max_packets,
                                                                                            args.idle_timeout), res)),
                         tr.layout.n_q, require_strings=False)
    finally:
        if viewer is not None:
            viewer.close()
    res.counts = dict(tr.counts) | rx.counts
    if tr.adaptive is not None:
        res.info["adaptive process noise (last scales)"] = tr.adaptive.summary()
    print_summary(opts, RunReport(res, rx.recording, n if opts.out is not None else None))
    return 0


def summary_row(report: RunReport) -> dict[str, str]:
    """This command's row of the multi-recording table."""
    from ..batch import estimator_row
    return estimator_row(report)
