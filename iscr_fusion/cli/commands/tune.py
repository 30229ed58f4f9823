"""``iscr-fusion tune``: noise parameters of a description learnt from a recording."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from ...conventions import DEFAULT_GATE
from .. import arguments
from ..options import MOTION_CHOICES, one_of, optional_one_of, probability, within
from ..tuning import TuneSettings, parse_params

if TYPE_CHECKING:
    from ...estimation.tuning.result import DescriptionEdit, Method, TuneResult
    from ...io.reader import Recording

Pin = Literal["auto", "drop", "prior"]
"""How ``--pin`` pins a weakly observable direction (:func:`~iscr_fusion.estimation.weak.pin_weak_directions`)."""
PIN_CHOICES: tuple[Pin, ...] = ("auto", "drop", "prior")
"""The values of :data:`Pin`."""
METHOD_CHOICES: tuple[Method, ...] = ("scoring", "lbfgs", "em")
"""The optimisers of ``--method`` (:data:`~iscr_fusion.conventions.TUNE_METHODS`)."""


def register(sub: Any) -> None:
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
    p.add_argument("--motion", choices=list(MOTION_CHOICES), default=None,
                   help="the hand-set motion model (default: the description's, else random_walk)")
    p.add_argument("--tendon-bias", action="store_true", help="estimate tendon biases (and tune bias_sigma)")
    p.add_argument("--gate", type=probability, default=DEFAULT_GATE, metavar="P",
                   help=f"the tracker's gate: readings it rejects are left out (default {DEFAULT_GATE})")
    p.add_argument("--no-gating", action="store_true", help="use every reading")
    p.add_argument("--method", choices=list(METHOD_CHOICES), default="scoring",
                   help="optimiser (default scoring: Fisher scoring)")
    p.add_argument("--pin", choices=list(PIN_CHOICES), default=None,
                   help="also pin the weakly observable directions in the tuned description (drop the mode "
                        "that carries one, or tighten its prior and process noise; auto: drop where one mode "
                        "carries it), then tune again on the pinned model")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress or summary")
    p.set_defaults(func=run)


@dataclass(frozen=True)
class TuneOptions:
    """``tune``: the recording, the hand-set and the tuned description, the time window [s], what
    is tuned and how (:class:`~iscr_fusion.cli.tuning.TuneSettings`), ``--pin`` (None: no
    pinning), ``--force``, ``--json`` and ``--quiet``."""

    bag: Path
    robot: Path
    out: Path
    start: float | None
    end: float | None
    settings: TuneSettings
    pin: Pin | None
    force: bool
    json: bool
    quiet: bool

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> TuneOptions:
        """From the parsed arguments."""
        settings = TuneSettings(tuple(args.params), optional_one_of(args.motion, MOTION_CHOICES, "--motion"),
                                bool(args.tendon_bias), None if args.no_gating else float(args.gate),
                                one_of(args.method, METHOD_CHOICES, "--method"))
        return cls(Path(args.bag), Path(args.robot), Path(args.out), args.start, args.end, settings,
                   optional_one_of(args.pin, PIN_CHOICES, "--pin"), bool(args.force), bool(args.json),
                   bool(args.quiet))

    @property
    def silent(self) -> bool:
        """No progress lines (``--quiet`` or ``--json``)."""
        return self.quiet or self.json


def run(args: argparse.Namespace) -> int:
    return tune_command(TuneOptions.from_args(args))


def tune_command(opts: TuneOptions) -> int:
    """Tune (see the command's description); the exit status."""
    from ..preflight import bag_input, file_input, file_output, preflight
    outs = preflight([bag_input(opts.bag), file_input(opts.robot, "robot description")],
                     [file_output(opts.out, "--out")], opts.force)
    from ...errors import BagError
    from ...io.descriptions import write_edits
    from ...io.reader import read_for_robot
    from ...kinematics.robot import Robot
    from ..outputs import writing
    from ..tuning import format_result, header, run_tune, to_json
    robot = Robot.from_yaml(opts.robot)
    rec = read_for_robot(opts.bag, robot, opts.start, opts.end)
    if not rec.measurements:
        raise BagError(f"{opts.bag}: no sensor messages of {robot.name} (in the time window)")
    res = run_tune(robot, rec, opts.settings, quiet=opts.silent)
    pinned = _pinned(opts, opts.pin, res, rec) if opts.pin is not None else Pinned(tuple(res.edits), ())
    with outs, writing():
        write_edits(opts.robot, outs.staged(opts.out), pinned.edits, header=header(res, opts.bag))
        outs.commit()
    if opts.json:
        print(to_json(res, pinned.notes))
    elif not opts.quiet:
        print(format_result(res, pinned.notes))
        print(f"  wrote {opts.out}")
    return 0


@dataclass(frozen=True)
class Pinned:
    """What ``--pin`` gives: the edits from the hand-set description to the written one, and its notes."""

    edits: tuple[DescriptionEdit, ...]
    notes: tuple[str, ...]


def _pinned(opts: TuneOptions, pin: Pin, res: TuneResult, rec: Recording) -> Pinned:
    """``--pin``: pin the weakly observable directions of the tuned description and tune again on
    the pinned model (the motion model kept); the edits from the hand-set description to that one,
    and the notes.  Without a direction to pin, the tuning's own edits and no notes."""
    from ...estimation.replay import run_tracker
    from ...estimation.tracker import TrackerParams
    from ...estimation.tuning.edits import description_edits
    from ...estimation.weak import mean_state, pin_weak_directions
    from ..tuning import run_tune
    s = opts.settings
    tuned = res.tuned_robot
    ekf = run_tracker(tuned, rec.measurements, TrackerParams(motion=res.motion, tendon_bias=s.tendon_bias))
    pinned, pins = pin_weak_directions(tuned, rec.measurements, mean_state(ekf.means, ekf.n_q), pin)
    if not pins or pinned.description == tuned.description:
        return Pinned(tuple(res.edits), ())
    again = run_tune(pinned, rec, replace(s, params=tuple(p for p in s.params if p != "motion"),
                                          motion=one_of(res.motion, MOTION_CHOICES, "the tuned motion")),
                     quiet=opts.silent)
    notes = [f"pinned: {n}" for n in pins]
    notes.append(f"tuned again on the pinned model: log-likelihood {again.loglik_after:.1f}")
    return Pinned(tuple(description_edits(res.robot.description, again.tuned_robot.description)), tuple(notes))
