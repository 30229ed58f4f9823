"""Glue shared by the estimator commands: read the input, write every output, print the summary.

Two paths:
* *held* (:func:`read_input`, :func:`finish`): the recording is read whole (``smooth``, ``static``,
  and every command that draws a rerun recording, whose time series need the whole run);
* *streamed* (:func:`open_stream`, :func:`write_stream`): measurements are read, estimated,
  propagated to the tip and backbone and written in one pass (``track``, ``smooth --window``),
  in memory that does not grow with the recording.

Either way only the topics used are read: the truth topics only when a rerun recording draws
the truth beside the estimate.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import BagError
from ..estimation.types import RunResult
from ..io.bags import CustomStrings, MeasurementStream, Recording, SensorCounts
from ..kinematics.robot import Robot
from .options import OutputOptions


@dataclass
class RunReport:
    """What one estimator run over one recording gives the summary (and the multi-bag table)."""

    res: RunResult
    rec: SensorCounts
    written: int | None = None


def prepare(args: argparse.Namespace, opts: OutputOptions) -> tuple[Robot, CustomStrings | None]:
    """The robot and the custom strings message of ``track``/``smooth``/``static``, after the output checks."""
    robot = Robot.from_yaml(args.robot)
    opts.check()
    if opts.out is not None and opts.out.resolve() == Path(args.bag).resolve():
        raise BagError(f"{opts.out}: the output would replace the input")
    custom = None
    if args.strings_msg is not None:
        if not args.strings_type or not args.values_field:
            raise BagError("--strings-msg needs --strings-type and --values-field")
        custom = CustomStrings.from_file(args.strings_msg, args.strings_type, args.values_field, args.names_field)
    return robot, custom


def read_input(args: argparse.Namespace, opts: OutputOptions) -> tuple[Robot, Recording]:
    """The robot and the whole recording (truth topics only when a viewer output draws them)."""
    from ..io.bags import read_for_robot
    robot, custom = prepare(args, opts)
    rec = read_for_robot(args.bag, robot, args.start, args.end, custom, truth=opts.viewer)
    if not rec.strings:
        raise BagError(f"{args.bag}: no {robot.topics['strings']} messages (in the time window)")
    return robot, rec


def open_stream(args: argparse.Namespace, robot: Robot, custom: CustomStrings | None) -> MeasurementStream:
    """The recording as a :class:`~iscr_fusion.io.bags.MeasurementStream` (open it with ``with``)."""
    from ..io.bags import stream_for_robot
    return stream_for_robot(args.bag, robot, args.start, args.end, custom)


def _require_strings(items: Iterable[Any], stream: MeasurementStream, robot: Robot) -> Iterator[Any]:
    yield from items
    if not stream.n_strings:  # raised inside the writer: no half-written output is left
        raise BagError(f"{stream.path}: no {robot.topics['strings']} messages (in the time window)")


def write_stream(opts: OutputOptions, robot: Robot, stream: Any, estimates: Iterable[Any], n_q: int,
                 require_strings: bool = True) -> int:
    """Propagate a stream of estimates (``t_ns``, ``mean``, ``cov``) to the tip and backbone and
    write them as they come (or only consume them without ``--out``); returns the number.
    ``stream`` is the :class:`~iscr_fusion.io.bags.MeasurementStream` read (a recording without
    strings messages is refused, its half-written output discarded, unless not ``require_strings``)."""
    from ..estimation.propagate import propagate_stream
    items = _require_strings(estimates, stream, robot) if require_strings else iter(estimates)
    if opts.out is None:
        return sum(1 for _ in items)
    from ..io.bags import write_estimates
    return write_estimates(opts.out, propagate_stream(robot, items, n_q, opts.points_per_segment,
                                                      propagation=opts.propagation),
                           robot.base_frame, storage=opts.storage, force=opts.force, robot=robot)


def finish(opts: OutputOptions, robot: Robot, rec: Recording, res: RunResult, log_viewer: bool = True) -> int:
    """Write the estimate bag (and the rerun recording when ``log_viewer``) of a held run and print the summary."""
    print_summary(opts, finish_report(opts, robot, rec, res, log_viewer))
    return 0


def finish_report(opts: OutputOptions, robot: Robot, rec: Recording, res: RunResult,
                  log_viewer: bool = True) -> RunReport:
    """:func:`finish` without the printing: write the outputs of a held run, return its report."""
    from ..estimation.propagate import to_estimates
    viewer = log_viewer and opts.viewer
    ests = to_estimates(robot, res, opts.points_per_segment, opts.propagation) if opts.out is not None or viewer else []
    if ests:
        res.info["tip and backbone covariance"] = f"{opts.propagation} propagation"
    if opts.out is not None:
        from ..io.bags import write_estimates
        write_estimates(opts.out, ests, robot.base_frame, storage=opts.storage, force=opts.force, robot=robot)
    if viewer:
        from ..viz.rerun_log import log_run
        log_run(robot, res, ests, rec.truth_backbone, rrd=opts.rrd, spawn=opts.spawn, connect=opts.connect,
                sigma=opts.sigma)
    return RunReport(res, rec, len(ests) if opts.out is not None else None)


def print_summary(opts: OutputOptions, report: RunReport) -> None:
    """The one-screen summary of a run (nothing with ``--quiet``)."""
    if opts.quiet:
        return
    from .report import summary_text
    print(summary_text(report.res, report.rec))
    if opts.out is not None and report.written is not None:
        print(f"  wrote {opts.out} ({opts.storage}, {report.written} estimates)")
    if opts.rrd is not None:
        print(f"  wrote {opts.rrd}")
