"""``iscr-fusion track``: the online EKF over a recording, or over live UDP sensor packets.

A recording is read, tracked, propagated and written in one pass (memory independent of its
length); with a rerun output (``--rrd``, ``--spawn``, ``--connect``) the run is held, as the
viewer's time series need all of it.  Several recordings: ``track BAG... --out-dir D --jobs N``.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...conventions import DEFAULT_GATE
from ...errors import IscrFusionError
from ...ros.bounds import MAX_LAG_S
from .. import arguments
from ..options import ModelOptions, Motion, OutputOptions, RecordingOptions, bounded, count, positive
from ..tuning import add_tune_flag

if TYPE_CHECKING:
    from ...estimation.online import OnlineSession
    from ...estimation.tracker import TrackerParams
    from ...estimation.types import Measurement
    from ...io.journal import JournalWriter
    from ...io.udp import LiveReceiver, Network
    from ...kinematics.robot import Robot
    from ...viz.rerun_log import LiveViewer
    from ..common import RunReport
    from ..outputs import OutputSet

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
    p.add_argument("--iterations", type=bounded("iterations"), default=1,
                   help="IEKF iterations per update (default 1: EKF)")
    p.add_argument("--divergence-window", type=positive(float, 3600.0), default=DIVERGENCE_WINDOW_S, metavar="S",
                   help="re-initialise the EKF from the static solve when its NIS stays above the 99.9%% bound "
                        f"for S seconds (default {DIVERGENCE_WINDOW_S:g})")
    p.add_argument("--udp", default=None, metavar="HOST:PORT", help="listen for live UDP sensor packets")
    p.add_argument("--allow", action="append", default=None, metavar="ADDR[/MASK]",
                   help="with --udp: accept packets from this address or network (repeatable; default: "
                        "loopback only, 127.0.0.0/8 and ::1)")
    p.add_argument("--key", type=Path, default=None, metavar="FILE",
                   help="with --udp: accept only packets authenticated (HMAC-SHA256, packet version 2) with "
                        "the shared key in FILE")
    p.add_argument("--max-packets", type=count(1, 1 << 62), default=None,
                   help="with --udp: stop after this many datagrams from allowed senders (an empty one too)")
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
    """An argparse type: a gate probability in (0, 1) (the bound the ROS node's ``gate`` shares)."""
    return bounded("gate")(text)


@dataclass(frozen=True)
class FilterOptions:
    """How the EKF filters: the model (:class:`~iscr_fusion.cli.options.ModelOptions`), the
    chi-square gate probability (None: ``--no-gating``), IEKF iterations, the divergence window
    [s], adaptive process noise and the fixed-lag smoother's window [s] (None: no smoother)."""

    model: ModelOptions
    gate: float | None
    iterations: int
    divergence_window_s: float
    adaptive: bool
    lag_s: float | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> FilterOptions:
        """``--motion``, ``--tendon-bias``, ``--tune``, ``--gate``/``--no-gating``, ``--iterations``,
        ``--divergence-window``, ``--adaptive``, ``--lag``."""
        return cls(ModelOptions.from_args(args), None if args.no_gating else float(args.gate), int(args.iterations),
                   float(args.divergence_window), bool(args.adaptive),
                   None if args.lag is None else float(args.lag))

    def params(self, motion: Motion) -> TrackerParams:
        """The tracker's :class:`~iscr_fusion.estimation.tracker.TrackerParams` with ``motion``."""
        from ...estimation.health import HealthConfig
        from ...estimation.tracker import TrackerParams
        return TrackerParams(motion=motion, tendon_bias=self.model.tendon_bias, gate=self.gate,
                             iterations=self.iterations, adaptive=self.adaptive,
                             health=HealthConfig(window_s=self.divergence_window_s))


@dataclass(frozen=True)
class TrackOptions:
    """``track`` of a recording: what it reads, writes, and how it filters."""

    recording: RecordingOptions
    output: OutputOptions
    filter: FilterOptions

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> TrackOptions:
        """The options of every recording of the command line (:meth:`for_input` picks one)."""
        return cls(RecordingOptions.from_args(args), OutputOptions.from_args(args), FilterOptions.from_args(args))

    def for_input(self, bag: Path, out: Path | None, one: bool) -> TrackOptions:
        """These options for the recording ``bag`` written to ``out`` (``one``: the only input,
        with its summary; else one of several, quiet)."""
        return replace(self, recording=self.recording.of(bag), output=self.output if one else
                       self.output.elsewhere(out))


@dataclass(frozen=True)
class LiveOptions:
    """``track --udp``: where to listen (``HOST:PORT``), the robot, when to stop (packets, idle
    seconds), the journal (None: :func:`default_journal`), the outputs, the filter, the senders
    allowed (``--allow``; none given: loopback only) and the shared key file (``--key``)."""

    udp: str
    robot: Path
    max_packets: int | None
    idle_timeout_s: float | None
    journal: Path | None
    output: OutputOptions
    filter: FilterOptions
    allow: tuple[str, ...] = ()
    key: Path | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> LiveOptions:
        """``--udp``, ``--robot``, ``--max-packets``, ``--idle-timeout``, ``--journal`` and the rest."""
        output = OutputOptions.from_args(args)
        return cls(str(args.udp), Path(args.robot), args.max_packets, args.idle_timeout,
                   args.journal or default_journal(output.out, output.rrd), output, FilterOptions.from_args(args),
                   tuple(args.allow or ()), args.key)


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
    from ..batch import BatchOptions, run_batch
    from ..common import print_report
    if args.udp:
        if args.bags:
            raise IscrFusionError("give a BAG or --udp HOST:PORT, not both")
        return run_live(LiveOptions.from_args(args))
    if not args.bags:
        raise IscrFusionError("track needs a BAG or --udp HOST:PORT")
    if args.allow or args.key:
        raise IscrFusionError("--allow and --key are for live sessions (--udp HOST:PORT)")
    opts = TrackOptions.from_args(args)
    return run_batch("track", BatchOptions.from_args(args, opts.recording.shared_inputs()), opts.for_input,
                     run_one, print_report)



def run_one(opts: TrackOptions) -> RunReport:
    """Track one recording into ``--out``: streamed, or held when a viewer draws it, ``--tune``
    first tunes on it or it is a live session's journal being recovered."""
    from ..common import prepare
    rec_opts, out, filt = opts.recording, opts.output, opts.filter
    prepared = prepare(rec_opts, out)  # the pre-flight first: a refused run ends before the imports below
    from ...estimation.replay import run_tracker
    from ...io.journal import is_journal
    from ..common import RunReport, checked, finish_report, open_stream, read_prepared, write_stream
    from ..progress import Progress
    from ..tuning import WeakWatch, motion_of, tuned_for_estimator, weak_info
    robot = prepared.robot
    motion = motion_of(filt.model.motion, robot)
    if out.viewer or filt.model.tune or is_journal(rec_opts.path):
        rec = read_prepared(rec_opts, prepared, truth=out.viewer)
        noise: dict[str, object] = {}
        if filt.model.tune:
            tuned = tuned_for_estimator(filt.model, robot, rec, filt.gate, out.quiet)
            robot, motion, noise = tuned.robot, tuned.motion, tuned.info
        with Progress("track", quiet=out.quiet, unit="msg") as bar:
            if filt.lag_s is None:
                res = run_tracker(robot, rec.measurements, filt.params(motion), progress=bar.callback)
            else:
                res = held_with_lag(session_for(robot, filt.params(motion), filt.lag_s, keep=True),
                                    rec.measurements, bar.callback)
        res.info.update(noise)
        res.info.update(weak_info(robot, rec.measurements, res))
        return finish_report(out, prepared.outputs, robot, rec, res)
    session = session_for(robot, filt.params(motion), filt.lag_s, keep=False)
    layout = session.tracker.layout
    watch = WeakWatch(robot)
    with Progress("track", quiet=out.quiet, unit="msg") as bar, open_stream(rec_opts, prepared) as stream:
        ests = session.run(watch.measurements(checked(robot, stream)), bar.callback, stream.total)
        n = write_stream(out, prepared.outputs, robot, stream, watch.estimates(ests), layout,
                         smoothed=filt.lag_s is not None)
    res = session.result
    res.info.update(watch.info())
    if n:
        res.info["tip and backbone covariance"] = f"{out.propagation} propagation"
    return RunReport(res, stream, n if out.out is not None else None)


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


def run_live(opts: LiveOptions) -> int:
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
    out = opts.output
    if out.with_truth:
        raise IscrFusionError("--with-truth copies the truth of a simulated recording; a live session has none")
    outs = out.check([file_input(opts.robot, "robot description"), file_input(opts.key, "--key")],
                     [Output(opts.journal, "--journal", OUT_JOURNAL) if opts.journal else None])
    from ...io.journal import JOURNAL_FAILED_EXIT, JournalWriter
    from ...io.udp import load_key, parse_allow, parse_host_port
    from ...kinematics.robot import Robot
    from ..common import print_summary
    from ..tuning import motion_of
    host, port = parse_host_port(opts.udp)
    allow = parse_allow(list(opts.allow))
    key = load_key(opts.key) if opts.key is not None else None
    robot = Robot.from_yaml(opts.robot)
    if opts.filter.model.tune:
        raise IscrFusionError("--tune needs a recording (tune with iscr-fusion tune, then track --udp)")
    params = opts.filter.params(motion_of(opts.filter.model.motion, robot))
    journal = JournalWriter(opts.journal) if opts.journal else None
    keep = True
    try:
        with stop_on_signal("stopping; writing what was received", "ignored: writing what was received"
                            ) as stop:
            report = _receive(opts, _Live(robot, params, outs, host, port, allow, key), journal, stop)
            print_summary(out, report)
        keep = False
        if journal is not None and journal.failed:
            if not out.quiet:
                print(journal.summary())
            return JOURNAL_FAILED_EXIT
        return 0
    except IscrFusionError as exc:
        if journal is None or not journal.records:
            raise
        which = f"the first {journal.records} packets received (the journal failed after them)" if journal.failed \
            else f"the {journal.records} packets received"
        raise IscrFusionError(f"{exc}; {which} are kept in {journal.path}: "
                              f"recover them with 'iscr-fusion track {journal.path} --robot {opts.robot} "
                              "--out BAG'") from None
    finally:
        if journal is not None:
            journal.close(keep=keep and journal.records > 0)


@dataclass(frozen=True)
class _Live:
    """A live session's robot, tracker parameters, staged outputs, address, the networks senders
    may come from and the packets' key (None: unauthenticated)."""

    robot: Robot
    params: TrackerParams
    outputs: OutputSet
    host: str
    port: int
    allow: list[Network]
    key: bytes | None


def _receive(opts: LiveOptions, live: _Live, journal: JournalWriter | None, stop: threading.Event) -> RunReport:
    """Receive and track until a stop condition, then write every output; the run's report."""
    from ...io.udp import LiveReceiver
    out, robot = opts.output, live.robot
    held = out.rrd is not None
    viewer = None
    if out.live_viewer:
        from ...viz.rerun_log import LiveViewer
        viewer = LiveViewer(robot, spawn=out.spawn, connect=out.connect, sigma=out.sigma,
                            points_per_segment=out.points_per_segment)
    rx = LiveReceiver(robot, live.host, live.port, on_estimate=viewer.log if viewer else None,
                      on_status=None if out.quiet else lambda line: print(f"  live: {line}", file=sys.stderr,
                                                                         flush=True),
                      journal=journal.append if journal else None, keep=held, allow=live.allow, key=live.key)
    session = session_for(robot, live.params, opts.filter.lag_s, keep=held, method="ekf (live udp)", live=True)
    if not out.quiet:
        from ...io.udp import describe_allow
        sys.stderr.write(f"listening on {live.host}:{rx.port} for packets from {describe_allow(live.allow)}"
                         f"{' authenticated with ' + str(opts.key) if live.key else ''} (Ctrl-C to stop)\n")
        sys.stderr.flush()
    try:
        if held:
            return _held(opts, live, rx, session, stop, viewer)
        return _streamed(opts, live, rx, session, stop, viewer)
    finally:
        if viewer is not None:
            viewer.close()


def _held(opts: LiveOptions, live: _Live, rx: LiveReceiver, session: OnlineSession, stop: threading.Event,
          viewer: LiveViewer | None) -> RunReport:
    """With ``--rrd``: the whole session is held, then written (the viewer was fed live)."""
    from ...io.checks import reading_faults
    from ...io.reader import Recording
    from ..common import finish_report
    if opts.filter.lag_s is None:
        res = rx.run(session, opts.max_packets, opts.idle_timeout_s, stop)
    else:
        from ...estimation.online import SmoothedState
        smoothed = [e for e in _shown(rx, viewer, session.run(rx.measurements(opts.max_packets, opts.idle_timeout_s,
                                                                               stop)))
                    if isinstance(e, SmoothedState)]
        rx.finish(session.result)
        res = attach_smoothed(session, smoothed)
    rec = rx.recording
    assert isinstance(rec, Recording)  # keep=True: the receiver holds the session
    rec.faults.update(reading_faults(live.robot, rec.measurements)[0])
    if viewer is not None:
        viewer.close()  # fed live: finish writes the bag, the .rrd and the summary
    _warn_empty(opts.output, rx)
    return finish_report(opts.output, live.outputs, live.robot, rec, res, log_viewer=False)


def _streamed(opts: LiveOptions, live: _Live, rx: LiveReceiver, session: OnlineSession,
              stop: threading.Event, viewer: LiveViewer | None) -> RunReport:
    """Without ``--rrd``: tracked and written in one pass."""
    from ...io.checks import ReadingAudit
    from ..common import RunReport, write_stream
    robot = live.robot
    audit = ReadingAudit(robot)

    def audited(ms: Iterable[Measurement]) -> Iterator[Measurement]:
        for m in ms:
            audit.add(m)
            yield m
        rx.recording.faults.update(audit.faults)

    ms = audited(rx.measurements(opts.max_packets, opts.idle_timeout_s, stop))
    n = write_stream(opts.output, live.outputs, robot, rx.recording, _shown(rx, viewer, session.run(ms)),
                     session.tracker.layout, require_strings=False, smoothed=opts.filter.lag_s is not None)
    res = session.result
    rx.finish(res)
    _warn_empty(opts.output, rx)
    return RunReport(res, rx.recording, n if opts.output.out is not None else None)


def _shown(rx: LiveReceiver, viewer: LiveViewer | None, ests: Iterable[Any]) -> Iterator[Any]:
    """The session's estimates, each shown as it passes: the EKF's by the receiver's status line
    (and its viewer), the fixed-lag smoother's in the viewer."""
    from ...estimation.online import SmoothedState
    for est in ests:
        if isinstance(est, SmoothedState):
            if viewer is not None:
                viewer.log_smoothed(est)
        else:
            rx.show(est)
        yield est


def _warn_empty(opts: OutputOptions, rx: LiveReceiver) -> None:
    if not rx.recording.n_strings:  # a warning: --quiet hides progress and summaries, never this
        c = rx.counts
        refused = sum(c.get(k, 0) for k in ("not_allowed", "unauthenticated", "forged", "replayed"))
        sys.stderr.write(f"iscr-fusion track: warning: no valid strings packet received "
                         f"({c['packets']} packets, {c['malformed']} malformed"
                         f"{f', {refused} from refused senders or replayed' if refused else ''})\n")


def summary_row(report: RunReport) -> dict[str, str]:
    """This command's row of the multi-recording table."""
    from ..batch import estimator_row
    return estimator_row(report)
