"""The bounds of the online estimator's settings, defined once: the command-line flags of
``track`` and ``ros`` (:func:`iscr_fusion.cli.options.bounded`) and the ROS node's parameters
(:meth:`iscr_fusion.ros.config.NodeConfig.checked`) read this one table, so a value one of
them refuses the others refuse too, with the same words.  (Here, in ``ros``, because the
command line may import ``ros`` but not the reverse; this module imports nothing heavy, so
``iscr-fusion --help`` stays light.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Bound:
    """A number's type and interval: ``lo <= v <= hi`` (``lo < v`` when ``lo_open``, ``v < hi``
    when ``hi_open``); ``integer`` values are whole numbers."""

    lo: float
    hi: float
    integer: bool = False
    lo_open: bool = False
    hi_open: bool = False

    def contains(self, v: float) -> bool:
        """Whether the finite number ``v`` lies in the interval."""
        above = v > self.lo if self.lo_open else v >= self.lo
        below = v < self.hi if self.hi_open else v <= self.hi
        return above and below

    def text(self) -> str:
        """What the bound requires (``must be an integer from 1 to 100``, ``must be in (0, 1)``)."""
        if self.integer:
            return f"must be an integer from {int(self.lo)} to {int(self.hi)}"
        return f"must be in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"

    def problem(self, v: object) -> str | None:
        """None when ``v`` is allowed, else the reason (for ``got v``): a bool, a string, a
        non-finite number, a float for an integer (``2.0`` too, as the command line refuses it)
        or a number outside the interval."""
        if isinstance(v, bool) or not isinstance(v, int if self.integer else (int, float)):
            return f"expected a{'n integer' if self.integer else ' number'}"
        if not math.isfinite(v):
            return "must be finite"
        return None if self.contains(v) else self.text()


MAX_ITERATIONS = 100
"""Largest number of IEKF iterations per update."""
MAX_LAG_S = 60.0
"""Largest fixed-lag smoother window [s] (the window's states are all held in the smoother)."""

BOUNDS: dict[str, Bound] = {
    "gate": Bound(0.0, 1.0, lo_open=True, hi_open=True),
    "iterations": Bound(1, MAX_ITERATIONS, integer=True),
    "points_per_segment": Bound(2, 1000, integer=True),
    "disks": Bound(2, 1000, integer=True),
    "sigma": Bound(0.0, 100.0, lo_open=True),
    "reorder": Bound(0.0, 10.0),
    "qos_depth": Bound(0, 1_000_000, integer=True),
    "output_depth": Bound(1, 100_000, integer=True),
    "marker_rate": Bound(0.0, 1000.0),
    "diagnostics_period": Bound(0.0, 3600.0, lo_open=True),
    "lag": Bound(0.0, MAX_LAG_S),
}
"""Every bounded setting by its ROS parameter name (the flag is ``--`` and the name with ``-``
for ``_``): the chi-square gate probability, IEKF iterations, backbone frames and URDF disks per
segment, the n-sigma of the drawn ellipsoids, the reorder hold [s], the sensor and output QoS
depths, the marker rate [Hz], the diagnostics period [s] and the fixed-lag smoother's window [s]
(0: none; ``track --lag`` takes the same bound, 0 excluded as it has no "off" value)."""
