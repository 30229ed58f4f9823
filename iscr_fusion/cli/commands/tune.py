"""``iscr-fusion tune``: noise parameters of a description learnt from a recording."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ...conventions import DEFAULT_GATE, MOTIONS
from .. import arguments
from ..options import probability, within
from ..tuning import parse_params

if TYPE_CHECKING:
    from ...estimation.tuning.result import DescriptionEdit, TuneResult
    from ...io.bags import Recording


def register(sub: Any) -> None:
    from ...conventions import TUNE_METHODS as METHODS
    from ...conventions import TUNE_PARAMS as PARAMS
    p = sub.add_parser("tune", help="learn the noise parameters of a description from a recording (no truth needed)",
                       description="Maximises the EKF's innovation log-likelihood of the recording over scales of "
                                   "the description's process_sigma (per segment coefficient group and per joint), "
                                   "sensor sigmas (per group: a segment's strings or tendons, the encoders), "
                                   "tendon bias_sigma, and the motion model; prints the parameters before and "
                                   "after with their uncertainty, the log-likelihood and the NIS per sensor group, "
                                   "and writes the tuned description (every other line kept).")
    p.add_argument("bag", type=Path, metavar="BAG", help="the recording: ROS 1 .bag or ROS 2 folder")
    p.add_argument("--robot", required=True, type=Path, metavar="ROBOT.yaml", help="the hand-set description")
    p.add_argument("--out", required=True, type=Path, metavar="TUNED.yaml", help="the tuned description")
    p.add_argument("--params", type=parse_params, default=list(PARAMS), metavar="LIST",
                   help=f"what to tune, comma-separated (default {','.join(PARAMS)})")
    p.add_argument("--start", type=within(-arguments.WINDOW_S, arguments.WINDOW_S), default=None, metavar="S",
                   help="skip messages before S seconds into the bag")
    p.add_argument("--end", type=within(-arguments.WINDOW_S, arguments.WINDOW_S), default=None, metavar="S",
                   help="stop at S seconds into the bag")
    p.add_argument("--motion", choices=list(MOTIONS), default=None,
                   help="the hand-set motion model (default: the description's, else random_walk)")
    p.add_argument("--tendon-bias", action="store_true", help="estimate tendon biases (and tune bias_sigma)")
    p.add_argument("--gate", type=probability, default=DEFAULT_GATE, metavar="P",
                   help=f"the tracker's gate: readings it rejects are left out (default {DEFAULT_GATE})")
    p.add_argument("--no-gating", action="store_true", help="use every reading")
    p.add_argument("--method", choices=list(METHODS), default="scoring",
                   help="optimiser (default scoring: Fisher scoring)")
    p.add_argument("--pin", choices=["auto", "drop", "prior"], default=None,
                   help="also pin the weakly observable directions in the tuned description (drop the mode "
                        "that carries one, or tighten its prior and process noise; auto: drop where one mode "
                        "carries it), then tune again on the pinned model")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress or summary")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...errors import BagError
    from ...io.bags import read_for_robot
    from ...io.descriptions import check_output, write_edits
    from ...kinematics.robot import Robot
    from ..tuning import format_result, header, run_tune, to_json
    robot = Robot.from_yaml(args.robot)
    check_output(args.robot, args.out, args.force)
    rec = read_for_robot(args.bag, robot, args.start, args.end)
    if not rec.measurements:
        raise BagError(f"{args.bag}: no sensor messages of {robot.name} (in the time window)")
    gate = None if args.no_gating else args.gate
    quiet = args.quiet or args.json
    res = run_tune(robot, rec, args.params, args.motion, args.tendon_bias, gate, args.method, quiet=quiet)
    edits, pin_notes = _pinned(args, res, rec, gate, quiet) if args.pin else (res.edits, [])
    write_edits(args.robot, args.out, edits, force=args.force, header=header(res, args.bag))
    if args.json:
        print(to_json(res, pin_notes))
    elif not args.quiet:
        print(format_result(res, pin_notes))
        print(f"  wrote {args.out}")
    return 0


def _pinned(args: argparse.Namespace, res: TuneResult, rec: Recording, gate: float | None, quiet: bool
            ) -> tuple[list[DescriptionEdit], list[str]]:
    """``--pin``: pin the weakly observable directions of the tuned description and tune again on
    the pinned model (the motion model kept); the edits from the hand-set description to that one,
    and the notes.  Without a direction to pin, the tuning's own edits and no notes."""
    from ...estimation.replay import run_tracker
    from ...estimation.tracker import TrackerParams
    from ...estimation.tuning.edits import description_edits
    from ...estimation.weak import mean_state, pin_weak_directions
    from ..tuning import run_tune
    tuned = res.tuned_robot
    ekf = run_tracker(tuned, rec.measurements, TrackerParams(motion=res.motion, tendon_bias=args.tendon_bias))
    pinned, pins = pin_weak_directions(tuned, rec.measurements, mean_state(ekf.means, ekf.n_q), args.pin)
    if not pins or pinned.description == tuned.description:
        return res.edits, []
    again = run_tune(pinned, rec, [p for p in args.params if p != "motion"], res.motion, args.tendon_bias, gate,
                     args.method, quiet=quiet)
    notes = [f"pinned: {n}" for n in pins]
    notes.append(f"tuned again on the pinned model: log-likelihood {again.loglik_after:.1f}")
    return description_edits(res.robot.description, again.tuned_robot.description), notes
