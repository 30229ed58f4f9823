"""Glue shared by the estimator commands: read the input, write every output, print the summary."""

from __future__ import annotations

import argparse

from ..errors import BagError
from ..estimation.propagate import to_estimates
from ..estimation.types import RunResult
from ..io.bags import CustomStrings, Recording, read_for_robot, write_estimates
from ..kinematics.robot import Robot
from .options import OutputOptions
from .report import summary_text


def read_input(args: argparse.Namespace, opts: OutputOptions) -> tuple[Robot, Recording]:
    """The robot and the recording of ``track``/``smooth``/``static``, after the output checks."""
    robot = Robot.from_yaml(args.robot)
    opts.check()
    if opts.out is not None and opts.out.resolve() == args.bag.resolve():
        raise BagError(f"{opts.out}: the output would replace the input")
    custom = None
    if args.strings_msg is not None:
        if not args.strings_type or not args.values_field:
            raise BagError("--strings-msg needs --strings-type and --values-field")
        custom = CustomStrings.from_file(args.strings_msg, args.strings_type, args.values_field, args.names_field)
    rec = read_for_robot(args.bag, robot, args.start, args.end, custom)
    if not rec.strings:
        raise BagError(f"{args.bag}: no {robot.topics['strings']} messages (in the time window)")
    return robot, rec


def finish(opts: OutputOptions, robot: Robot, rec: Recording, res: RunResult, log_viewer: bool = True) -> int:
    """Write the estimate bag (and the rerun recording when ``log_viewer``) and print the summary."""
    viewer = log_viewer and opts.viewer
    ests = to_estimates(robot, res, opts.points_per_segment, opts.propagation) if opts.out is not None or viewer else []
    if ests:
        res.info["tip and backbone covariance"] = f"{opts.propagation} propagation"
    if opts.out is not None:
        write_estimates(opts.out, ests, robot.base_frame, storage=opts.storage, force=opts.force, robot=robot)
    if viewer:
        from ..viz.rerun_log import log_run
        log_run(robot, res, ests, rec.truth_backbone, rrd=opts.rrd, spawn=opts.spawn, connect=opts.connect,
                sigma=opts.sigma)
    if not opts.quiet:
        print(summary_text(res, rec))
        if opts.out is not None:
            print(f"  wrote {opts.out} ({opts.storage}, {len(ests)} estimates)")
        if opts.rrd is not None:
            print(f"  wrote {opts.rrd}")
    return 0
