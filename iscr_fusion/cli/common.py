"""Glue shared by the estimator commands: read the input, write every output, print the summary.

The pre-flight runs before the numerical libraries are imported, so a refused run ends at once.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

from ..errors import BagError, IscrFusionError
from .options import OutputOptions
from .outputs import writing
from .preflight import bag_input, file_input

if TYPE_CHECKING:
    from ..estimation.types import RunResult
    from ..io.bags import Recording
    from ..kinematics.robot import Robot


def read_input(args: argparse.Namespace, opts: OutputOptions) -> tuple[Robot, Recording]:
    """The robot and the recording of ``track``/``smooth``/``static``, after the output checks."""
    opts.check([bag_input(args.bag), file_input(args.robot, "robot description"),
                file_input(args.strings_msg, "message definition")])
    from ..io.bags import CustomStrings
    from ..io.checks import check_readings
    from ..io.journal import read_bag_or_journal
    from ..kinematics.robot import Robot
    robot = Robot.from_yaml(args.robot)
    custom = None
    if args.strings_msg is not None:
        if not args.strings_type or not args.values_field:
            raise BagError("--strings-msg needs --strings-type and --values-field")
        custom = CustomStrings.from_file(args.strings_msg, args.strings_type, args.values_field, args.names_field)
    rec = read_bag_or_journal(args.bag, robot, args.start, args.end, custom)
    if not rec.strings:
        raise BagError(f"{args.bag}: no {robot.topics['strings']} messages (in the time window)")
    check_readings(robot, rec)
    return robot, rec


def finish(opts: OutputOptions, robot: Robot, rec: Recording, res: RunResult, log_viewer: bool = True) -> int:
    """Write the estimate bag and the rerun recording, stream to the viewers (unless ``log_viewer``
    is False: they were fed live), all or nothing, then print the summary."""
    from ..estimation.propagate import to_estimates
    from ..io.bags import write_estimates
    from .report import summary_text
    viewer = log_viewer and opts.live_viewer
    ests = to_estimates(robot, res, opts.points_per_segment) if opts.out is not None or opts.viewer else []
    outs = opts.outputs
    with outs, writing():
        if opts.out is not None:
            write_estimates(outs.staged(opts.out), ests, robot.base_frame, storage=opts.storage)
        if viewer or opts.rrd is not None:
            from ..viz.rerun_log import log_run
            log_run(robot, res, ests, rec.truth_backbone, rrd=outs.path(opts.rrd), spawn=opts.spawn and viewer,
                    connect=opts.connect if viewer else None, sigma=opts.sigma)
        outs.commit()
    if not opts.quiet:
        print(summary_text(res, rec))
        if opts.out is not None:
            print(f"  wrote {opts.out} ({opts.storage}, {len(ests)} estimates)")
        if opts.rrd is not None:
            print(f"  wrote {opts.rrd}")
    return 0


@contextmanager
def gtsam_errors() -> Iterator[None]:
    """gtsam's ``RuntimeError`` (an indeterminate or ill-posed system) as one error line."""
    try:
        yield
    except RuntimeError as exc:
        first = (str(exc).strip().splitlines() or ["RuntimeError"])[0]
        raise IscrFusionError(f"the factor graph cannot be solved ({first})") from None
