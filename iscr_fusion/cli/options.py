"""Typed options built once from the parsed arguments, and the argument types of the parser.

Every command reads its :class:`argparse.Namespace` once, into frozen dataclasses (this module's
:class:`OutputOptions`, :class:`RecordingOptions`, :class:`ModelOptions`, and each command's own),
and never writes into it; what a function produces it returns.  Choices are typed:
:data:`Motion`, :data:`RobustLoss`, :data:`Propagation` and :data:`Storage` are ``Literal`` types
whose values are those of :mod:`iscr_fusion.conventions` (:mod:`~iscr_fusion.cli.choices`,
``tests/cli/test_options.py``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path

from ..conventions import DEFAULT_PROPAGATION, POINTS_PER_SEGMENT, TUNE_PARAMS
from .choices import (  # re-exported: the options' choices
    MOTION_CHOICES,
    PROPAGATION_CHOICES,
    ROBUST_CHOICES,
    STORAGE_CHOICES,
    Motion,
    Propagation,
    RobustLoss,
    Storage,
    one_of,
    optional_one_of,
)
from .outputs import OutputSet
from .preflight import Input, Output, bag_output, file_input, file_output, preflight

__all__ = [  # the choices are re-exported from .choices, where they are defined
    "DEFAULT_PROPAGATION_CHOICE", "MOTION_CHOICES", "PROPAGATION_CHOICES", "ROBUST_CHOICES", "STORAGE_CHOICES",
    "CustomStringsOptions", "ModelOptions", "Motion", "OutputOptions", "Propagation", "RecordingOptions",
    "RobustLoss", "Storage", "count", "finite", "nonnegative", "one_of", "optional_one_of", "positive",
    "probability", "seed", "within",
]

DEFAULT_PROPAGATION_CHOICE: Propagation = one_of(DEFAULT_PROPAGATION, PROPAGATION_CHOICES, "propagation")
""":data:`~iscr_fusion.conventions.DEFAULT_PROPAGATION` as a :data:`Propagation`."""


@dataclass(frozen=True)
class OutputOptions:
    """Where and how a command writes its outputs.

    out : estimate or recording bag (None: no bag).  storage : ``mcap``, ``sqlite3`` or ``ros1``
        (when ``--storage`` is not given: ``ros1`` for an ``--out`` ending in ``.bag``, else ``mcap``).
    force : replace existing outputs.  rrd : rerun recording file.  spawn / connect : stream to a
    spawned / a running rerun viewer (gRPC URL).  sigma : n-sigma of the drawn ellipsoids.
    points_per_segment : backbone frames per segment.  quiet : no progress bar or summary.
    propagation : how state covariances reach the tip and backbone (``linear`` or ``unscented``).
    with_truth : copy the recording's truth topics into the estimate bag (``--with-truth``).
    """

    out: Path | None = None
    storage: Storage = "mcap"
    force: bool = False
    rrd: Path | None = None
    spawn: bool = False
    connect: str | None = None
    sigma: float = 2.0
    points_per_segment: int = POINTS_PER_SEGMENT
    propagation: Propagation = DEFAULT_PROPAGATION_CHOICE
    quiet: bool = False
    with_truth: bool = False

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> OutputOptions:
        """The options of any subcommand (flags a subcommand does not have take their defaults)."""
        given = vars(args)
        d = cls()
        out = given.get("out", d.out)
        storage = given.get("storage")
        if storage is None:
            storage = "ros1" if out is not None and Path(out).suffix == ".bag" else d.storage
        return cls(out=None if out is None else Path(out), storage=one_of(storage, STORAGE_CHOICES, "--storage"),
                   force=bool(given.get("force", d.force)), rrd=given.get("rrd", d.rrd),
                   spawn=bool(given.get("spawn", d.spawn)), connect=given.get("connect", d.connect),
                   sigma=float(given.get("sigma", d.sigma)),
                   points_per_segment=int(given.get("points_per_segment", d.points_per_segment)),
                   propagation=one_of(given.get("propagation", d.propagation), PROPAGATION_CHOICES, "--propagation"),
                   quiet=bool(given.get("quiet", d.quiet)), with_truth=bool(given.get("with_truth", d.with_truth)))

    def elsewhere(self, out: Path | None) -> OutputOptions:
        """These options for one input of several (``--out-dir``): ``out`` instead, quiet."""
        return replace(self, out=out, quiet=True)

    @property
    def viewer(self) -> bool:
        """Whether anything goes to rerun (a file or a viewer)."""
        return self.rrd is not None or self.spawn or self.connect is not None

    @property
    def live_viewer(self) -> bool:
        """Whether a viewer (not only a file) receives the stream."""
        return self.spawn or self.connect is not None

    def check(self, inputs: Iterable[Input | None] = (), extra: Iterable[Output | None] = ()) -> OutputSet:
        """The pre-flight, before any work (:func:`~iscr_fusion.cli.preflight.preflight`): the
        ``inputs`` and the outputs ``out``, ``rrd`` and ``extra`` (never an input or each other;
        existing ones only with ``force``), an unreachable ``connect`` viewer and ``spawn``
        without a display.  Returns the run's :class:`~iscr_fusion.cli.outputs.OutputSet`: the
        caller writes into it and commits it."""
        self._check_viewer()
        return preflight(inputs, [bag_output(self.out, self.storage), file_output(self.rrd, "--rrd"), *extra],
                         self.force)

    def _check_viewer(self) -> None:
        if self.connect or self.spawn:
            from ..viz.rerun_log import check_display, check_viewer
            if self.connect:
                check_viewer(self.connect)
            if self.spawn:
                check_display()


@dataclass(frozen=True)
class CustomStringsOptions:
    """A custom strings message instead of ``sensor_msgs/JointState``: its ``.msg`` definition
    (``msg``), type name, the field with the readings [m] and the one with the names."""

    msg: Path | None = None
    type_name: str | None = None
    values_field: str | None = None
    names_field: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> CustomStringsOptions:
        """``--strings-msg``, ``--strings-type``, ``--values-field``, ``--names-field`` (absent: none)."""
        given = vars(args)
        return cls(given.get("strings_msg"), given.get("strings_type"), given.get("values_field"),
                   given.get("names_field"))


@dataclass(frozen=True)
class RecordingOptions:
    """What an estimator command reads: the recording ``bag`` (None until one of the inputs is
    chosen), the robot description, the time window [s into the bag] and a custom strings message."""

    bag: Path | None
    robot: Path
    start: float | None = None
    end: float | None = None
    custom: CustomStringsOptions = CustomStringsOptions()

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RecordingOptions:
        """``--robot``, ``--start``, ``--end`` and the custom message flags (no bag chosen yet)."""
        return cls(None, Path(args.robot), args.start, args.end, CustomStringsOptions.from_args(args))

    def of(self, bag: Path) -> RecordingOptions:
        """These options for the recording ``bag``."""
        return replace(self, bag=bag)

    @property
    def path(self) -> Path:
        """The chosen recording (``ValueError`` before one is chosen: a programming error)."""
        if self.bag is None:
            raise ValueError("internal: no recording chosen")
        return self.bag

    def shared_inputs(self) -> tuple[Input, ...]:
        """What every recording's run reads besides its bag: the description and the message definition."""
        return tuple(i for i in (file_input(self.robot, "robot description"),
                                 file_input(self.custom.msg, "message definition")) if i is not None)


@dataclass(frozen=True)
class ModelOptions:
    """The estimation model of ``track`` and ``smooth``: ``motion`` (``--motion``; None: the
    description's, else random walk), tendon biases, and ``--tune`` with what it tunes."""

    motion: Motion | None = None
    tendon_bias: bool = False
    tune: bool = False
    tune_params: tuple[str, ...] = TUNE_PARAMS

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ModelOptions:
        """``--motion``, ``--tendon-bias``, ``--tune``, ``--tune-params``."""
        return cls(optional_one_of(args.motion, MOTION_CHOICES, "--motion"), bool(args.tendon_bias),
                   bool(args.tune), tuple(args.tune_params))


def positive(kind: type[float] | type[int] = float, maximum: float = math.inf) -> Callable[[str], float]:
    """An argparse type: a finite number > 0 (and <= ``maximum``)."""
    def parse(text: str) -> float:
        v = _parse_number(kind, text)
        if not 0 < v <= maximum:
            bound = "" if maximum == math.inf else f" and <= {maximum:g}"
            raise argparse.ArgumentTypeError(f"must be > 0{bound}, got {text}")
        return v
    return parse


def _parse_number(kind: type[float] | type[int], text: str) -> float:
    try:
        v = kind(text)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"not {'an integer' if kind is int else 'a number'}: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return v


def finite(text: str) -> float:
    """An argparse type: a finite number."""
    return _parse_number(float, text)


def within(lo: float, hi: float) -> Callable[[str], float]:
    """An argparse type: a finite number in ``[lo, hi]``."""
    def parse(text: str) -> float:
        v = _parse_number(float, text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be from {lo:g} to {hi:g}, got {text}")
        return v
    return parse


def nonnegative(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    v = _parse_number(float, text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def count(minimum: int = 1, maximum: int = 1 << 31) -> Callable[[str], int]:
    """An argparse type: an integer in ``[minimum, maximum]``."""
    def parse(text: str) -> int:
        v = int(_parse_number(int, text))
        if not minimum <= v <= maximum:
            raise argparse.ArgumentTypeError(f"must be an integer from {minimum} to {maximum}, got {text}")
        return v
    return parse


seed = count(0, (1 << 32) - 1)
"""An argparse type: a random seed, an integer from 0 to 2^32 - 1."""


def probability(text: str) -> float:
    """An argparse type: a probability in [0, 1)."""
    v = _parse_number(float, text)
    if not 0 <= v < 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return v


def bounded(name: str) -> Callable[[str], float]:
    """An argparse type: a number within the bound of setting ``name``
    (:data:`iscr_fusion.ros.bounds.BOUNDS`, the one the ROS node's parameters obey)."""
    from ..ros.bounds import BOUNDS
    bound = BOUNDS[name]

    def parse(text: str) -> float:
        v = _parse_number(int if bound.integer else float, text)
        problem = bound.problem(v)
        if problem is not None:
            raise argparse.ArgumentTypeError(f"{problem}, got {text}")
        return v
    return parse
