"""Glue shared by the estimator commands: read the input, write every output, print the summary.

Two paths:
* *held* (:func:`read_prepared`, :func:`finish_report`): the recording is read whole (``smooth``, ``static``,
  a journal being recovered, and every command that draws a rerun recording, whose time series
  need the whole run);
* *streamed* (:func:`open_stream`, :func:`write_stream`): measurements are read, estimated,
  propagated to the tip and backbone and written in one pass (``track``, ``smooth --window``),
  in memory that does not grow with the recording.

Either way only the topics used are read: the truth topics only when a rerun recording draws
the truth beside the estimate.  The pre-flight (:func:`prepare`, :meth:`OutputOptions.check`) runs first, before
the numerical libraries are imported, so a refused run ends at once; every output is staged and
moved into place only when all are complete (:mod:`iscr_fusion.cli.outputs`), on both paths.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from ..errors import BagError, IscrFusionError
from .options import OutputOptions, RecordingOptions
from .outputs import OutputSet, writing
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


@dataclass(frozen=True)
class Prepared:
    """A run after its pre-flight: the robot, the custom strings message (or None) and the
    run's staged outputs (:class:`~iscr_fusion.cli.outputs.OutputSet`, committed by the writer)."""

    robot: Robot
    custom: CustomStrings | None
    outputs: OutputSet


class StateNames(Protocol):
    """The estimation state's size and names, as a :class:`~iscr_fusion.estimation.models.StateLayout` gives them."""

    @property
    def n_q(self) -> int: ...

    @property
    def names(self) -> Sequence[str]: ...


def prepare(rec: RecordingOptions, opts: OutputOptions) -> Prepared:
    """The pre-flight of ``track``/``smooth``/``static`` (inputs and outputs), then the robot and
    the custom strings message."""
    custom_opts = rec.custom
    outs = opts.check([bag_input(rec.bag), file_input(rec.robot, "robot description"),
                       file_input(custom_opts.msg, "message definition")])
    from ..io.reader import CustomStrings
    from ..kinematics.robot import Robot
    robot = Robot.from_yaml(rec.robot)
    custom = None
    if custom_opts.msg is not None:
        if not custom_opts.type_name or not custom_opts.values_field:
            raise BagError("--strings-msg needs --strings-type and --values-field")
        custom = CustomStrings.from_file(custom_opts.msg, custom_opts.type_name, custom_opts.values_field,
                                         custom_opts.names_field)
    return Prepared(robot, custom, outs)


def read_prepared(rec: RecordingOptions, prepared: Prepared, truth: bool) -> Recording:
    """After :func:`prepare`: the whole recording (or live-session journal; the truth topics only
    when ``truth``, i.e. a viewer output draws them), its reading faults counted."""
    from ..io.checks import check_readings
    from ..io.journal import read_bag_or_journal
    robot = prepared.robot
    recording = read_bag_or_journal(rec.path, robot, rec.start, rec.end, prepared.custom, truth=truth)
    if not recording.strings:
        raise BagError(f"{rec.path}: no {robot.topics['strings']} messages (in the time window)")
    check_readings(robot, recording)
    return recording


def open_stream(rec: RecordingOptions, prepared: Prepared) -> MeasurementStream:
    """The recording as a :class:`~iscr_fusion.io.stream.MeasurementStream` (open it with ``with``)."""
    from ..io.stream import stream_for_robot
    return stream_for_robot(rec.path, prepared.robot, rec.start, rec.end, prepared.custom)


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


def write_stream(opts: OutputOptions, outs: OutputSet, robot: Robot, stream: SensorCounts,
                 estimates: Iterable[Any], layout: StateNames, require_strings: bool = True,
                 smoothed: bool = False) -> int:
    """Propagate a stream of estimates (``t_ns``, ``mean``, ``cov``) to the tip and backbone and
    write them as they come to the staged ``--out`` of ``outs`` (or only consume them without
    ``--out``), then move the run's outputs into place; returns the number.  ``stream`` is the
    :class:`~iscr_fusion.io.stream.MeasurementStream` read (a recording without strings messages
    is refused, its half-written output discarded, unless not ``require_strings``); ``layout``
    the estimation state's (its axial strains stretch the outputs); ``smoothed``: the stream also
    carries a fixed-lag smoother's estimates (marked ``smoothed``, written on their own topics; the
    number returned counts the others)."""
    items = _require_strings(estimates, stream, robot) if require_strings else iter(estimates)
    with outs, writing():
        if opts.out is None:
            n = sum(1 for e in items if not getattr(e, "smoothed", False))
        else:
            from ..estimation.propagate import propagate_stream, strain_columns
            from ..io.writer import write_estimates
            n = write_estimates(outs.staged(opts.out),
                                propagate_stream(robot, items, layout.n_q, opts.points_per_segment,
                                                 propagation=opts.propagation,
                                                 strain=strain_columns(robot, layout.names)),
                                robot.base_frame, storage=opts.storage, robot=robot,
                                truth=truth_source(opts, getattr(stream, "path", None)), sigma=opts.sigma,
                                smoothed=smoothed)
        outs.commit()
    return n


def truth_source(opts: OutputOptions, path: object) -> Path | None:
    """The recording whose truth topics go into the estimate bag (``--with-truth``), else None."""
    if not opts.with_truth:
        return None
    from ..io.journal import is_journal
    if not isinstance(path, Path) or is_journal(path):
        raise IscrFusionError("--with-truth copies the truth of a simulated recording (a bag), "
                              "not of a live session or its journal")
    return path


def finish_report(opts: OutputOptions, outs: OutputSet, robot: Robot, rec: Recording, res: RunResult,
                  log_viewer: bool = True) -> RunReport:
    """Write the estimate bag and the rerun recording of a held run into ``outs``, stream to the
    viewers (unless ``log_viewer`` is False: they were fed live), all or nothing; return its report."""
    from ..estimation.propagate import to_estimates
    viewer = log_viewer and opts.live_viewer
    ests = to_estimates(robot, res, opts.points_per_segment, opts.propagation) \
        if opts.out is not None or opts.viewer else []
    lagged = []
    if res.smoothed is not None and (opts.out is not None or opts.viewer):
        lagged = to_estimates(robot, res.smoothed, opts.points_per_segment, opts.propagation)
        for e in lagged:
            e.smoothed = True
    if ests:
        res.info["tip and backbone covariance"] = f"{opts.propagation} propagation"
    with outs, writing():
        if opts.out is not None:
            from ..io.writer import write_estimates
            write_estimates(outs.staged(opts.out), ests + lagged, robot.base_frame, storage=opts.storage, robot=robot,
                            truth=truth_source(opts, getattr(rec, "path", None)), sigma=opts.sigma,
                            smoothed=res.smoothed is not None)
        if viewer or opts.rrd is not None:
            from ..viz.rerun_log import log_run
            log_run(robot, res, ests, rec.truth_backbone, rrd=outs.path(opts.rrd), spawn=opts.spawn and viewer,
                    connect=opts.connect if viewer else None, sigma=opts.sigma, smoothed=lagged)
        outs.commit()
    return RunReport(res, rec, len(ests) if opts.out is not None else None)


class WithOutput(Protocol):
    """The options of an estimator command: they hold its :class:`~iscr_fusion.cli.options.OutputOptions`."""

    @property
    def output(self) -> OutputOptions: ...


def print_report(opts: WithOutput, report: RunReport) -> None:
    """The summary of one recording's run (``track``, ``smooth``, ``static``)."""
    print_summary(opts.output, report)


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
