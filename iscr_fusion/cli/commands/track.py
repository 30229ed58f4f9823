"""``iscr-fusion track``: the online EKF over a recording, or over live UDP sensor packets.

A recording is read, tracked, propagated and written in one pass (memory independent of its
length); with a rerun output (``--rrd``, ``--spawn``, ``--connect``) the run is held, as the
viewer's time series need all of it.  Several recordings: ``track BAG... --out-dir D --jobs N``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...conventions import DEFAULT_GATE
from ...errors import IscrFusionError
from .. import arguments
from ..options import OutputOptions, count, positive, probability
from ..tuning import add_tune_flag

if TYPE_CHECKING:
    from ..common import RunReport

MAX_ITERATIONS = 100
"""Largest ``--iterations`` of the iterated EKF."""
MAX_LAG_S = 60.0
"""Largest ``--lag`` [s] (the window's states are all held in the smoother)."""
DIVERGENCE_WINDOW_S = 1.0
"""Default ``--divergence-window`` [s] (:data:`iscr_fusion.estimation.health.DIVERGENCE_WINDOW_S`)."""


def register(sub: Any) -> None:
    p = sub.add_parser("track", help="online EKF over a recording (or live UDP input); writes an estimate bag",
                       description="Causal EKF tracking (filterpy) of the joint angles and modal coefficients, "
                                   "with chi-square gating per sensor group. Replays BAG (read, tracked and "
                                   "written in one pass), or listens for the robot's UDP sensor packets with "
                                   "--udp (format: datasets/README.md). Several BAGs with --out-dir D run in "
                                   "parallel with --jobs N.")
    arguments.estimator(p, bag_required=False)
    p.add_argument("--gate", type=gate_probability, default=DEFAULT_GATE, metavar="P",
                   help=f"chi-square gate probability per sensor group (default {DEFAULT_GATE})")
    p.add_argument("--no-gating", action="store_true", help="accept every reading")
    p.add_argument("--iterations", type=count(1, MAX_ITERATIONS), default=1,
                   help="IEKF iterations per update (default 1: EKF)")
    p.add_argument("--divergence-window", type=positive(float, 3600.0), default=DIVERGENCE_WINDOW_S, metavar="S",
                   help="re-initialise the EKF from the static solve when its NIS stays above the 99.9%% bound "
                        f"for S seconds (default {DIVERGENCE_WINDOW_S:g})")
    p.add_argument("--udp", default=None, metavar="HOST:PORT", help="listen for live UDP sensor packets")
    p.add_argument("--max-packets", type=count(1, 1 << 62), default=None,
                   help="with --udp: stop after this many packets")
    p.add_argument("--idle-timeout", type=positive(), default=None, metavar="S",
                   help="with --udp: stop when no packet arrived for S seconds")
    p.add_argument("--lag", type=positive(float, MAX_LAG_S), default=None, metavar="S",
                   help="also run a fixed-lag smoother over the last S seconds beside the EKF (the same messages "
                        "and models; the estimates of smooth --window S): each state's smoothed estimate, stamped "
                        "with its measurement time, once it is S old, on /iscr/estimate/smoothed/*")
    p.add_argument("--adaptive", action="store_true",
                   help="adapt the process noise to the recent innovations (covariance matching, bounded)")
    add_tune_flag(p)
    p.add_argument("--journal", type=Path, default=None, metavar="FILE",
                   help="with --udp: journal every packet here while receiving (default: OUT.journal beside "
                        "--out, else beside --rrd); deleted once the outputs are complete, else recover with "
                        "'iscr-fusion track FILE --robot ROBOT.yaml --out BAG'")
    p.set_defaults(func=run)


def gate_probability(text: str) -> float:
    """An argparse type: a gate probability in (0, 1)."""
    v = probability(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1), got {text}")
    return v


def _gate(args: argparse.Namespace) -> float | None:
    return None if args.no_gating else float(args.gate)


def _params(args: argparse.Namespace, motion: str) -> Any:
    """The tracker's :class:`~iscr_fusion.estimation.tracker.TrackerParams` from the flags."""
    from ...estimation.health import HealthConfig
    from ...estimation.tracker import TrackerParams
    return TrackerParams(motion=motion, tendon_bias=bool(args.tendon_bias), gate=_gate(args),
                         iterations=int(args.iterations), adaptive=bool(args.adaptive),
                         health=HealthConfig(window_s=float(args.divergence_window)))


def session_for(robot: Any, params: Any, lag_s: float | None, *, keep: bool, method: str = "ekf",
                live: bool = False) -> Any:
    """The :class:`~iscr_fusion.estimation.online.OnlineSession` of a run: with ``lag_s``, a
    :class:`~iscr_fusion.estimation.smoother.FixedLagSmoother` over the last ``lag_s`` seconds beside
    its EKF (same motion and biases); ``live``: its window is shortened when it cannot keep up."""
    from ...estimation.online import LagBudget, OnlineSession
    smoother = None
    if lag_s is not None:
        from ...estimation.smoother import FixedLagSmoother
        smoother = FixedLagSmoother(robot, lag_s, params.motion, params.tendon_bias)
    return OnlineSession(robot, params, keep=keep, method=method, smoother=smoother,
                         budget=LagBudget() if live and smoother is not None else None)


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
    it, ``--tune`` first tunes on it or it is a live session's journal being recovered."""
    from ..common import prepare
    opts = OutputOptions.from_args(args)
    robot, custom = prepare(args, opts)  # the pre-flight first: a refused run ends before the imports below
    from ...estimation.replay import run_tracker
    from ...io.journal import is_journal
    from ..common import RunReport, checked, finish_report, open_stream, read_prepared, write_stream
    from ..progress import Progress
    from ..tuning import WeakWatch, motion_of, tuned_for_estimator, weak_info
    if opts.viewer or args.tune or is_journal(args.bag):
        rec = read_prepared(args, opts, robot, custom)
        noise: dict[str, object] = {}
        if args.tune:
            robot, args.motion, noise = tuned_for_estimator(args, robot, rec, _gate(args))
        with Progress("track", quiet=opts.quiet, unit="msg") as bar:
            if args.lag is None:
                res = run_tracker(robot, rec.measurements, _params(args, motion_of(args, robot)),
                                  progress=bar.callback)
            else:
                res = held_with_lag(session_for(robot, _params(args, motion_of(args, robot)), args.lag, keep=True),
                                    rec.measurements, bar.callback)
        res.info.update(noise)
        res.info.update(weak_info(robot, rec.measurements, res))
        return finish_report(opts, robot, rec, res)
    session = session_for(robot, _params(args, motion_of(args, robot)), args.lag, keep=False)
    layout = session.tracker.layout
    watch = WeakWatch(robot)
    with Progress("track", quiet=opts.quiet, unit="msg") as bar, open_stream(args, robot, custom) as stream:
        ests = session.run(watch.measurements(checked(robot, stream)), bar.callback, stream.total)
        n = write_stream(opts, robot, stream, watch.estimates(ests), layout.n_q, names=layout.names,
                         smoothed=args.lag is not None)
    res = session.result
    res.info.update(watch.info())
    if n:
        res.info["tip and backbone covariance"] = f"{opts.propagation} propagation"
    return RunReport(res, stream, n if opts.out is not None else None)


def held_with_lag(session: Any, measurements: Any, progress: Any = None) -> Any:
    """Run ``session`` (with a smoother) over a held recording: its result, with the smoothed
    stream as ``result.smoothed`` (a :class:`~iscr_fusion.estimation.types.RunResult`)."""
    from ...estimation.online import SmoothedState
    smoothed = [e for e in session.run(measurements, progress, len(measurements)) if isinstance(e, SmoothedState)]
    return attach_smoothed(session, smoothed)


def attach_smoothed(session: Any, smoothed: list[Any]) -> Any:
    """``session.result`` with ``smoothed`` (estimates of its fixed-lag smoother) as ``result.smoothed``."""
    from ...estimation.types import RunResult
    res = session.result
    layout = session.tracker.layout
    sm = RunResult(f"fixed-lag smoother ({session.smoother.window_s:g} s lag)", [e.t_ns for e in smoothed],
                   [e.mean for e in smoothed], [e.cov for e in smoothed], layout.n_q, list(layout.names))
    sm.elapsed_s = session.smoother.busy_s
    res.smoothed = sm
    return res


def default_journal(out: Path | None, rrd: Path | None) -> Path | None:
    """The journal of a live session: ``OUT.journal`` beside ``--out``, else beside ``--rrd``, else none."""
    base = out if out is not None else rrd
    return None if base is None else base.with_name(base.name + ".journal")


def run_live(args: argparse.Namespace, opts: OutputOptions) -> int:
    """``track --udp``: receive, track and write (the viewer is fed as packets arrive).

    Without ``--rrd`` the session is tracked and written in one pass (memory independent of its
    length); an ``.rrd`` is drawn from the whole session's results, so with ``--rrd`` the
    session is held and written when it ends.  Either way every output is staged and moved into
    place only when all are complete.  Everything received is journalled
    (:mod:`iscr_fusion.io.journal`) and, once received, always written: the first Ctrl-C or
    SIGTERM stops receiving, later ones are reported and ignored until the outputs are
    complete; when they cannot be written the journal is kept and the error line says how to
    recover the session from it.
    """
    from ...safeio import stop_on_signal
    from ..preflight import OUT_JOURNAL, Output, file_input
    journal_path = args.journal or default_journal(opts.out, opts.rrd)
    opts.check([file_input(args.robot, "robot description")],
               [Output(journal_path, "--journal", OUT_JOURNAL) if journal_path else None])
    from ...estimation.online import SmoothedState
    from ...io.checks import ReadingAudit, reading_faults
    from ...io.journal import JournalWriter
    from ...io.udp import LiveReceiver, parse_host_port
    from ...kinematics.robot import Robot
    from ..common import RunReport, finish_report, print_summary, write_stream
    from ..tuning import motion_of
    host, port = parse_host_port(args.udp)
    robot = Robot.from_yaml(args.robot)
    if args.tune:
        raise IscrFusionError("--tune needs a recording (tune with iscr-fusion tune, then track --udp)")
    args.motion = motion_of(args, robot)
    journal = JournalWriter(journal_path) if journal_path else None
    keep = True
    held = opts.rrd is not None
    try:
        with stop_on_signal("stopping; writing what was received", "ignored: writing what was received"
                            ) as stop:
            viewer = None
            if opts.live_viewer:
                from ...viz.rerun_log import LiveViewer
                viewer = LiveViewer(robot, spawn=opts.spawn, connect=opts.connect, sigma=opts.sigma,
                                    points_per_segment=opts.points_per_segment)
            rx = LiveReceiver(robot, host, port, on_estimate=viewer.log if viewer else None,
                              on_status=None if opts.quiet else lambda line: print(f"  live: {line}", file=sys.stderr,
                                                                                  flush=True),
                              journal=journal.append if journal else None, keep=held)
            session = session_for(robot, _params(args, args.motion), args.lag, keep=held, method="ekf (live udp)",
                                  live=True)
            layout = session.tracker.layout
            if not opts.quiet:
                sys.stderr.write(f"listening on {host}:{rx.port} (Ctrl-C to stop)\n")
                sys.stderr.flush()
            audit = ReadingAudit(robot)

            def audited(ms: Any) -> Any:
                for m in ms:
                    audit.add(m)
                    yield m
                rx.recording.faults.update(audit.faults)

            def shown(ests: Any) -> Any:
                for est in ests:
                    if isinstance(est, SmoothedState):
                        if viewer is not None:
                            viewer.log_smoothed(est)
                    else:
                        rx.show(est)
                    yield est

            try:
                if held and args.lag is not None:
                    smoothed = [e for e in shown(session.run(rx.measurements(args.max_packets, args.idle_timeout,
                                                                             stop)))
                                if isinstance(e, SmoothedState)]
                    rx.finish(session.result)
                    res = attach_smoothed(session, smoothed)
                elif held:
                    res = rx.run(session, args.max_packets, args.idle_timeout, stop)
                if held:
                    rx.recording.faults.update(reading_faults(robot, rx.recording.measurements)[0])  # type: ignore[union-attr]
                    if viewer is not None:
                        viewer.close()  # fed live: finish writes the bag, the .rrd and the summary
                        viewer = None
                    _warn_empty(opts, rx)
                    report = finish_report(opts, robot, rx.recording, res, log_viewer=False)  # type: ignore[arg-type]
                else:
                    ms = audited(rx.measurements(args.max_packets, args.idle_timeout, stop))
                    n = write_stream(opts, robot, rx.recording, shown(session.run(ms)), layout.n_q,
                                     require_strings=False, names=layout.names, smoothed=args.lag is not None)
                    res = session.result
                    rx.finish(res)
                    _warn_empty(opts, rx)
                    report = RunReport(res, rx.recording, n if opts.out is not None else None)
            finally:
                if viewer is not None:
                    viewer.close()
            print_summary(opts, report)
        keep = False
        return 0
    except IscrFusionError as exc:
        if journal is None or not journal.records:
            raise
        raise IscrFusionError(f"{exc}; the {journal.records} packets received are kept in {journal.path}: "
                              f"recover them with 'iscr-fusion track {journal.path} --robot {args.robot} "
                              "--out BAG'") from None
    finally:
        if journal is not None:
            journal.close(keep=keep and journal.records > 0)


def _warn_empty(opts: OutputOptions, rx: Any) -> None:
    if not rx.recording.n_strings and not opts.quiet:
        sys.stderr.write(f"iscr-fusion track: warning: no valid strings packet received "
                         f"({rx.counts['packets']} packets, {rx.counts['malformed']} malformed)\n")


def summary_row(report: RunReport) -> dict[str, str]:
    """This command's row of the multi-recording table."""
    from ..batch import estimator_row
    return estimator_row(report)
