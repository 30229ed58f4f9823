"""The data the estimators take and give: :class:`Measurement` in, estimates out.

Estimators know nothing of files: bags, UDP packets and ROS messages are turned into
:class:`Measurement` s by :mod:`iscr_fusion.io` (or the ROS node), and the estimates are
written back by it.  Times are integer nanoseconds.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .._typing import Array, IntArray
from ..errors import IscrFusionError

KINDS = ("strings", "joints")
"""Measurement kinds: a strings message (string potentiometers) or a joints message (revolute
encoders and actuation-tendon readings), as on the two sensor topics of ``datasets/README.md``
section 3."""


@dataclass
class Measurement:
    """One sensor message: ``t_ns`` [ns], ``kind`` (``strings`` or ``joints``) and readings by name
    [m for strings and tendons, rad for joints]."""

    t_ns: int
    kind: str
    readings: dict[str, float]


def strings_of(measurements: Iterable[Measurement]) -> list[Measurement]:
    """The strings messages of a sequence, in order."""
    return [m for m in measurements if m.kind == "strings"]


def nearest_indices(times: IntArray | Sequence[int], stamps: IntArray | Sequence[int]) -> IntArray:
    """Index of the element of the sorted ``times`` nearest to each of ``stamps`` (ties go to the
    earlier one; 0 when ``times`` is empty).

    The association rule of every estimator that pairs messages by time: the joints messages
    attached to the smoother's states (:func:`attach_nearest`), the joints message of each of the
    static solve's samples.  Distances are taken in unsigned 64-bit arithmetic: exact for any two
    int64 stamps, with no overflow.
    """
    t = np.asarray(times, dtype=np.int64)
    s = np.asarray(stamps, dtype=np.int64)
    if not len(t):
        return np.zeros(s.shape, dtype=np.int64)
    i = np.searchsorted(t, s)  # t[i - 1] < s <= t[i]
    u = np.uint64
    left = t[np.maximum(i - 1, 0)]
    right = t[np.minimum(i, len(t) - 1)]
    earlier = (i == len(t)) | ((i > 0) & (s.view(u) - left.view(u) <= right.view(u) - s.view(u)))
    out: IntArray = np.where(earlier, np.maximum(i - 1, 0), i).astype(np.int64)
    return out


def nearest_index(times: IntArray | Sequence[int], t_ns: int) -> int:
    """:func:`nearest_indices` of one stamp."""
    return int(nearest_indices(times, [int(t_ns)])[0])


def attach_nearest(times: IntArray | Sequence[int], messages: Iterable[Measurement],
                   attached: Sequence[list[dict[str, float]]]) -> None:
    """Append the readings of every message to ``attached[k]``, ``k`` the state nearest in time
    (:func:`nearest_indices`): how joints messages are attached to the smoother's states, for a
    whole recording and for a stream's pending states alike."""
    msgs = list(messages)
    for m, k in zip(msgs, nearest_indices(times, [m.t_ns for m in msgs]).tolist()):
        attached[k].append(m.readings)


def check_increasing(times: Sequence[int]) -> None:
    """The state times of a smoother must strictly increase (``IscrFusionError`` naming the first
    pair that does not): two states at one time, or in reverse, make no process model.  The bag
    reader's stamp policy (``datasets/README.md`` section 3) guarantees it for recordings.  With no
    time at all there is no state to estimate."""
    if not len(times):
        raise IscrFusionError("no strings message: the smoother has no state to estimate")
    for k in range(1, len(times)):
        if times[k] <= times[k - 1]:
            raise IscrFusionError(f"strings message {k} is stamped {times[k]} ns, not after message {k - 1} "
                                  f"({times[k - 1]} ns): the smoother needs strictly increasing stamps")


@dataclass
class Estimate:
    """One estimate at ``t_ns``: state mean (n,) and covariance (n, n), tip pose and 6x6
    covariance (``datasets/README.md`` section 4), backbone frames (N, 4, 4) and their 3x3
    position covariances (N, 3, 3).  ``strain``: (segment position, state index) of each axial strain
    of the state, which the tip and backbone are stretched by (:mod:`iscr_fusion.estimation.propagate`)."""

    t_ns: int
    mean: Array
    cov: Array
    tip: Array
    tip_cov: Array
    backbone: Array
    backbone_cov: Array | None = None
    strain: tuple[tuple[int, int], ...] = ()
    smoothed: bool = False
    """The fixed-lag smoother's stream beside the EKF (written on the ``/iscr/estimate/smoothed/*`` topics)."""


@dataclass
class EstimateTrack:
    """A time series of estimates as arrays (as read back from an estimate bag).

    ``t_ns`` (K,), ``tip`` (K, 4, 4), ``tip_cov`` (K, 6, 6), ``backbone`` one (N, 4, 4) per
    estimate, ``mean``/``cov`` the estimation state per estimate (empty when not stored).
    """

    t_ns: IntArray
    tip: Array
    tip_cov: Array
    backbone: list[Array]
    mean: list[Array]
    cov: list[Array]


@dataclass
class NisTally:
    """Running NIS statistics of a streamed run (constant memory, instead of a list of every NIS).

    ``count`` updates, ``nis_sum`` their NIS, ``dof_sum`` their degrees of freedom and ``above``
    the number above the 97.5% chi-square quantile of their own dof.
    """

    count: int = 0
    nis_sum: float = 0.0
    dof_sum: int = 0
    above: int = 0
    _quantiles: dict[int, float] = field(default_factory=dict, repr=False)

    def add(self, nis: float, dof: int) -> None:
        """Count one update's NIS with its ``dof``."""
        q = self._quantiles.get(dof)
        if q is None:
            from scipy.stats import chi2
            q = self._quantiles[dof] = float(chi2.ppf(0.975, dof))
        self.count += 1
        self.nis_sum += nis
        self.dof_sum += dof
        self.above += nis > q


@dataclass
class RunResult:
    """Estimates at every strings message, with diagnostics for the summary.

    ``nis`` holds (nis, dof) per update (EKF) or per whitened-residual factor group (smoother).
    ``rejected``, ``innovations``, ``predicted`` and ``measured`` are per estimate (for plots).
    A streamed run (:meth:`~iscr_fusion.estimation.online.OnlineSession.run`, ``keep=False``) keeps none of these
    lists, only ``nis_tally``, ``n_estimates`` and the counts.
    """

    method: str
    t_ns: list[int]
    means: list[Array]
    covs: list[Array]
    n_q: int
    state_names: list[str]
    nis: list[tuple[float, int]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    elapsed_s: float = 0.0
    info: dict[str, object] = field(default_factory=dict)
    rejected: list[list[str]] = field(default_factory=list)
    innovations: list[dict[str, float]] = field(default_factory=list)
    predicted: list[dict[str, float]] = field(default_factory=list)
    measured: list[dict[str, float]] = field(default_factory=list)
    nis_tally: NisTally | None = None
    """Streamed runs keep their NIS here (and no per-estimate lists)."""
    n_estimates: int | None = None
    """Streamed runs: the number of estimates (the lists above stay empty)."""
    smoothed: RunResult | None = None
    """A held run with ``--lag``: the fixed-lag smoother's stream beside the EKF's."""

    @property
    def estimate_count(self) -> int:
        """Number of estimates of the run (streamed or held)."""
        return len(self.t_ns) if self.n_estimates is None else self.n_estimates


def sorted_by_time(measurements: Sequence[Measurement]) -> list[Measurement]:
    """The measurements in stamp order (stable for equal stamps)."""
    return sorted(measurements, key=lambda m: m.t_ns)
