"""Typed options built once from the parsed arguments, and the argument types of the parser."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from ..conventions import DEFAULT_PROPAGATION, POINTS_PER_SEGMENT
from ..errors import OutputError
from .outputs import OutputSet
from .preflight import Input, Output, bag_output, file_output, preflight


@dataclass(frozen=True)
class OutputOptions:
    """Where and how a command writes its outputs.

    out : estimate or recording bag (None: no bag).  storage : ``mcap``, ``sqlite3`` or ``ros1``
        (when ``--storage`` is not given: ``ros1`` for an ``--out`` ending in ``.bag``, else ``mcap``).
    force : replace existing outputs.  rrd : rerun recording file.  spawn / connect : stream to a
    spawned / a running rerun viewer (gRPC URL).  sigma : n-sigma of the drawn ellipsoids.
    points_per_segment : backbone frames per segment.  quiet : no progress bar or summary.
    propagation : how state covariances reach the tip and backbone (``linear`` or ``unscented``).
    """

    out: Path | None = None
    storage: str = "mcap"
    force: bool = False
    rrd: Path | None = None
    spawn: bool = False
    connect: str | None = None
    sigma: float = 2.0
    points_per_segment: int = POINTS_PER_SEGMENT
    propagation: str = DEFAULT_PROPAGATION
    quiet: bool = False

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> OutputOptions:
        """The options of any subcommand (flags a subcommand does not have take their defaults)."""
        given = dict(vars(args))
        defaults = cls()
        if given.get("storage") is None:
            out = given.get("out")
            given["storage"] = "ros1" if out is not None and Path(out).suffix == ".bag" else defaults.storage
        return cls(**{k: given.get(k, getattr(defaults, k)) for k in cls.__dataclass_fields__})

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
        without a display.  Returns the run's :class:`~iscr_fusion.cli.outputs.OutputSet`, also
        kept as :attr:`outputs`."""
        self._check_viewer()
        outs = preflight(inputs, [bag_output(self.out, self.storage), file_output(self.rrd, "--rrd"), *extra],
                         self.force)
        object.__setattr__(self, "_outputs", outs)
        return outs

    @property
    def outputs(self) -> OutputSet:
        """The :class:`~iscr_fusion.cli.outputs.OutputSet` of the last :meth:`check`."""
        outs: OutputSet | None = getattr(self, "_outputs", None)
        if outs is None:
            raise OutputError("internal: the outputs were not checked before the work")
        return outs

    def _check_viewer(self) -> None:
        if self.connect or self.spawn:
            from ..viz.rerun_log import check_display, check_viewer
            if self.connect:
                check_viewer(self.connect)
            if self.spawn:
                check_display()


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
