"""Glue shared by the estimator commands: read the input, write every output, print the summary.

Two paths:
* *held* (:func:`read_input`, :func:`finish`): the recording is read whole (``smooth``, ``static``,
  a journal being recovered, and every command that draws a rerun recording, whose time series
  need the whole run);
* *streamed* (:func:`open_stream`, :func:`write_stream`): measurements are read, estimated,
  propagated to the tip and backbone and written in one pass (``track``, ``smooth --window``),
  in memory that does not grow with the recording.

Either way only the topics used are read: the truth topics only when a rerun recording draws
the truth beside the estimate.  The pre-flight (:meth:`OutputOptions.check`) runs first, before
the numerical libraries are imported, so a refused run ends at once; every output is staged and
moved into place only when all are complete (:mod:`iscr_fusion.cli.outputs`), on both paths.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..errors import BagError, IscrFusionError
from .options import OutputOptions
from .outputs import writing
from .preflight import bag_input, file_input

if TYPE_CHECKING:
    from ..estimation.types import Measurement, RunResult
    from ..io.reader import CustomStrings, Recording, SensorCounts
    from ..io.stream import MeasurementStream
    from ..kinematics.robot import Robot


@dataclass
class RunReport:
    """What one estimator run over one recording gives the summary (and the multi-bag table)."""

    res: RunResult
    rec: SensorCounts
    written: int | None = None


def prepare(args: argparse.Namespace, opts: OutputOptions) -> tuple[Robot, CustomStrings | None]:
    """The pre-flight of ``track``/``smooth``/``static`` (inputs and outputs), then the robot and
    the custom strings message."""
    opts.check([bag_input(args.bag), file_input(args.robot, "robot description"),
                file_input(args.strings_msg, "message definition")])
    from ..io.reader import CustomStrings
    from ..kinematics.robot import Robot
    robot = Robot.from_yaml(args.robot)
    custom = None
    if args.strings_msg is not None:
        if not args.strings_type or not args.values_field:
            raise BagError("--strings-msg needs --strings-type and --values-field")
        custom = CustomStrings.from_file(args.strings_msg, args.strings_type, args.values_field, args.names_field)
    return robot, custom


def read_input(args: argparse.Namespace, opts: OutputOptions) -> tuple[Robot, Recording]:
    """The robot and the whole recording (or live-session journal; truth topics only when a
    viewer output draws them), after the pre-flight; its reading faults counted."""
    robot, custom = prepare(args, opts)
    return robot, read_prepared(args, opts, robot, custom)


def read_prepared(args: argparse.Namespace, opts: OutputOptions, robot: Robot,
                  custom: CustomStrings | None) -> Recording:
    """:func:`read_input` after :func:`prepare`: the whole recording (or journal)."""
    from ..io.checks import check_readings
    from ..io.journal import read_bag_or_journal
    rec = read_bag_or_journal(args.bag, robot, args.start, args.end, custom, truth=opts.viewer)
    if not rec.strings:
        raise BagError(f"{args.bag}: no {robot.topics['strings']} messages (in the time window)")
    check_readings(robot, rec)
    return rec


def open_stream(args: argparse.Namespace, robot: Robot, custom: CustomStrings | None) -> MeasurementStream:
    """The recording as a :class:`~iscr_fusion.io.stream.MeasurementStream` (open it with ``with``)."""
    from ..io.stream import stream_for_robot
    return stream_for_robot(args.bag, robot, args.start, args.end, custom)


def checked(robot: Robot, stream: MeasurementStream) -> Iterator[Measurement]:
    """The stream's messages, their reading faults counted into ``stream.faults`` as they pass
    (:class:`~iscr_fusion.io.checks.ReadingAudit`, the rule of :func:`~iscr_fusion.io.checks.check_readings`);
    a stream in which no reading was usable is refused at its end (inside the writer: no output is left)."""
    from ..io.checks import ReadingAudit
    audit = ReadingAudit(robot)
    for m in stream:
        audit.add(m)
        yield m
    audit.finish(stream)


def _require_strings(items: Iterable[Any], stream: SensorCounts, robot: Robot) -> Iterator[Any]:
    yield from items
    if not stream.n_strings:  # raised inside the writer: no half-written output is left
        raise BagError(f"{stream.path}: no {robot.topics['strings']} messages (in the time window)")


def write_stream(opts: OutputOptions, robot: Robot, stream: Any, estimates: Iterable[Any], n_q: int,
                 require_strings: bool = True, names: Sequence[str] = ()) -> int:
    """Propagate a stream of estimates (``t_ns``, ``mean``, ``cov``) to the tip and backbone and
    write them as they come to the staged ``--out`` (or only consume them without ``--out``),
    then move the run's outputs into place; returns the number.  ``stream`` is the
    :class:`~iscr_fusion.io.stream.MeasurementStream` read (a recording without strings messages
    is refused, its half-written output discarded, unless not ``require_strings``); ``names`` the
    estimation state's names (its axial strains stretch the outputs)."""
    items = _require_strings(estimates, stream, robot) if require_strings else iter(estimates)
    outs = opts.outputs
    with outs, writing():
        if opts.out is None:
            n = sum(1 for _ in items)
        else:
            from ..estimation.propagate import propagate_stream, strain_columns
            from ..io.writer import write_estimates
            n = write_estimates(outs.staged(opts.out),
                                propagate_stream(robot, items, n_q, opts.points_per_segment,
                                                 propagation=opts.propagation,
                                                 strain=strain_columns(robot, names)),
                                robot.base_frame, storage=opts.storage, robot=robot)
        outs.commit()
    return n


def finish(opts: OutputOptions, robot: Robot, rec: Recording, res: RunResult, log_viewer: bool = True) -> int:
    """Write the outputs of a held run (:func:`finish_report`) and print the summary."""
    print_summary(opts, finish_report(opts, robot, rec, res, log_viewer))
    return 0


def finish_report(opts: OutputOptions, robot: Robot, rec: Recording, res: RunResult,
                  log_viewer: bool = True) -> RunReport:
    """Write the estimate bag and the rerun recording of a held run, stream to the viewers
    (unless ``log_viewer`` is False: they were fed live), all or nothing; return its report."""
    from ..estimation.propagate import to_estimates
    viewer = log_viewer and opts.live_viewer
    ests = to_estimates(robot, res, opts.points_per_segment, opts.propagation) \
        if opts.out is not None or opts.viewer else []
    if ests:
        res.info["tip and backbone covariance"] = f"{opts.propagation} propagation"
    outs = opts.outputs
    with outs, writing():
        if opts.out is not None:
            from ..io.writer import write_estimates
            write_estimates(outs.staged(opts.out), ests, robot.base_frame, storage=opts.storage, robot=robot)
        if viewer or opts.rrd is not None:
            from ..viz.rerun_log import log_run
            log_run(robot, res, ests, rec.truth_backbone, rrd=outs.path(opts.rrd), spawn=opts.spawn and viewer,
                    connect=opts.connect if viewer else None, sigma=opts.sigma)
        outs.commit()
    return RunReport(res, rec, len(ests) if opts.out is not None else None)


def print_summary(opts: OutputOptions, report: RunReport) -> None:
    """The one-screen summary of a run (nothing with ``--quiet``; the warning naming isolated
    sensors on stderr, also with ``--quiet``)."""
    from .report import isolation_warnings, summary_text
    for line in isolation_warnings(report.res):
        print(line, file=sys.stderr)
    if opts.quiet:
        return
    print(summary_text(report.res, report.rec))
    if opts.out is not None and report.written is not None:
        print(f"  wrote {opts.out} ({opts.storage}, {report.written} estimates)")
    if opts.rrd is not None:
        print(f"  wrote {opts.rrd}")


@contextmanager
def gtsam_errors() -> Iterator[None]:
    """gtsam's ``RuntimeError`` (an indeterminate or ill-posed system) as one error line."""
    try:
        yield
    except RuntimeError as exc:
        first = (str(exc).strip().splitlines() or ["RuntimeError"])[0]
        raise IscrFusionError(f"the factor graph cannot be solved ({first})") from None
