"""``iscr-fusion track``: the online EKF over a recording, or over live UDP sensor packets."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ...conventions import DEFAULT_GATE
from ...errors import IscrFusionError
from .. import arguments
from ..options import OutputOptions, count, positive, probability

MAX_ITERATIONS = 100
"""Largest ``--iterations`` of the iterated EKF."""
DIVERGENCE_WINDOW_S = 1.0
"""Default ``--divergence-window`` [s] (:data:`iscr_fusion.estimation.health.DIVERGENCE_WINDOW_S`)."""


def register(sub: Any) -> None:
    p = sub.add_parser("track", help="online EKF over a recording (or live UDP input); writes an estimate bag",
                       description="Causal EKF tracking (filterpy) of the joint angles and modal coefficients, "
                                   "with chi-square gating per sensor group. Replays BAG, or listens for the "
                                   "robot's UDP sensor packets with --udp (format: datasets/README.md).")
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


def _health(args: argparse.Namespace) -> Any:
    from ...estimation.health import HealthConfig
    return HealthConfig(window_s=float(args.divergence_window))


def run(args: argparse.Namespace) -> int:
    opts = OutputOptions.from_args(args)
    if args.udp:
        return run_live(args, opts)
    if args.bag is None:
        raise IscrFusionError("track needs a BAG or --udp HOST:PORT")
    from ..common import finish, read_input
    robot, rec = read_input(args, opts)  # the pre-flight first: a refused run ends before the imports below
    from ...estimation.replay import run_tracker
    from ..progress import Progress
    with Progress("track", quiet=opts.quiet, unit="msg") as bar:
        res = run_tracker(robot, rec.measurements, motion=args.motion, gate=_gate(args),
                          iterations=args.iterations, tendon_bias=args.tendon_bias, progress=bar.callback,
                          health=_health(args))
    return finish(opts, robot, rec, res)


def default_journal(out: Path | None, rrd: Path | None) -> Path | None:
    """The journal of a live session: ``OUT.journal`` beside ``--out``, else beside ``--rrd``, else none."""
    base = out if out is not None else rrd
    return None if base is None else base.with_name(base.name + ".journal")


def run_live(args: argparse.Namespace, opts: OutputOptions) -> int:
    """``track --udp``: receive, track, then write the outputs (the viewer is fed as packets arrive).

    Everything received is journalled (:mod:`iscr_fusion.io.journal`) and, once received, always
    written: the first Ctrl-C or SIGTERM stops receiving, later ones are reported and ignored
    until the outputs are complete; when they cannot be written the journal is kept and the
    error line says how to recover the session from it.
    """
    from ...safeio import stop_on_signal
    from ..preflight import OUT_JOURNAL, Output, file_input
    journal_path = args.journal or default_journal(opts.out, opts.rrd)
    opts.check([file_input(args.robot, "robot description")],
               [Output(journal_path, "--journal", OUT_JOURNAL) if journal_path else None])
    from ...io.checks import reading_faults
    from ...io.journal import JournalWriter
    from ...io.udp import LiveReceiver, parse_host_port
    from ...kinematics.robot import Robot
    from ..common import finish
    host, port = parse_host_port(args.udp)
    robot = Robot.from_yaml(args.robot)
    journal = JournalWriter(journal_path) if journal_path else None
    keep = True
    try:
        with stop_on_signal("stopping; writing what was received", "ignored: writing what was received"
                            ) as stop:
            viewer = None
            if opts.live_viewer:
                from ...viz.rerun_log import LiveViewer
                viewer = LiveViewer(robot, spawn=opts.spawn, connect=opts.connect, sigma=opts.sigma,
                                    points_per_segment=opts.points_per_segment)
            rx = LiveReceiver(robot, host, port, args.motion, _gate(args), args.iterations, args.tendon_bias,
                              on_estimate=viewer.log if viewer else None,
                              on_status=None if opts.quiet else lambda line: print(f"  live: {line}", file=sys.stderr,
                                                                                  flush=True),
                              journal=journal.append if journal else None, health=_health(args))
            if not opts.quiet:
                sys.stderr.write(f"listening on {host}:{rx.port} (Ctrl-C to stop)\n")
                sys.stderr.flush()
            res = rx.run(args.max_packets, args.idle_timeout, stop)
            rx.recording.faults.update(reading_faults(robot, rx.recording.measurements)[0])
            if stop.is_set():
                sys.stderr.write("iscr-fusion track: interrupted; writing outputs\n")
            if not rx.recording.strings and not opts.quiet:
                sys.stderr.write(f"iscr-fusion track: warning: no valid strings packet received "
                                 f"({rx.counts['packets']} packets, {rx.counts['malformed']} malformed)\n")
            if viewer is not None:
                viewer.close()  # the viewer was fed live: finish writes the bag, the .rrd and the summary
            status = finish(opts, robot, rx.recording, res, log_viewer=False)
        keep = False
        return status
    except IscrFusionError as exc:
        if journal is None or not journal.records:
            raise
        raise IscrFusionError(f"{exc}; the {journal.records} packets received are kept in {journal.path}: "
                              f"recover them with 'iscr-fusion track {journal.path} --robot {args.robot} "
                              "--out BAG'") from None
    finally:
        if journal is not None:
            journal.close(keep=keep and journal.records > 0)
