"""Typed options built once from the parsed arguments, and the argument types of the parser."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..conventions import DEFAULT_PROPAGATION, POINTS_PER_SEGMENT
from ..errors import OutputError


@dataclass(frozen=True)
class OutputOptions:
    """Where and how a command writes its outputs.

    out : estimate or recording bag (None: no bag).  storage : ``mcap``, ``sqlite3`` or ``ros1``.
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
        given = vars(args)
        defaults = cls()
        return cls(**{k: given.get(k, getattr(defaults, k)) for k in cls.__dataclass_fields__})

    @property
    def viewer(self) -> bool:
        """Whether anything goes to rerun (a file or a viewer)."""
        return self.rrd is not None or self.spawn or self.connect is not None

    @property
    def live_viewer(self) -> bool:
        """Whether a viewer (not only a file) receives the stream."""
        return self.spawn or self.connect is not None

    def check(self) -> None:
        """Before any work: refuse an existing ``out``/``rrd`` (unless ``force``), an unreachable
        ``connect`` viewer and ``spawn`` without a display."""
        for path in (self.out, self.rrd):
            if path is not None and path.exists() and not self.force:
                raise OutputError(f"{path}: exists already (use --force to replace it)")
        if self.connect or self.spawn:
            from ..viz.rerun_log import check_display, check_viewer
            if self.connect:
                check_viewer(self.connect)
            if self.spawn:
                check_display()


def positive(kind: type[float] | type[int] = float) -> Callable[[str], float]:
    """An argparse type: a number > 0."""
    def parse(text: str) -> float:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return v
    return parse


def probability(text: str) -> float:
    """An argparse type: a probability in [0, 1)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 <= v < 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return v
