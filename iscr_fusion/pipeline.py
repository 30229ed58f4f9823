"""Glue between recordings, estimators and outputs, shared by ``track``, ``smooth`` and ``demo``."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from .bag import Estimate, Measurement, Recording
from .propagate import backbone_with_covariance, tip_with_covariance
from .robot import Robot
from .tracker import TrackEstimate, Tracker

Array = NDArray[np.float64]


@dataclass
class RunResult:
    """Estimates at every strings message, with diagnostics for the summary.

    ``nis`` holds (nis, dof) per update (EKF) or per whitened-residual factor group (smoother).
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


class EstimateRecorder:
    """Collects one estimate per strings message into a :class:`RunResult`.

    The estimate recorded for a strings message at time ``t`` is the tracker's state after every
    message stamped ``t`` (e.g. a joints message with the same stamp), so it is taken when the
    next message with another stamp arrives, or at :meth:`flush`.  Bag replay and live UDP input
    use this same rule.
    """

    def __init__(self, out: RunResult, tracker: Tracker) -> None:
        self.out = out
        self.tracker = tracker
        self.pending: tuple[Measurement, TrackEstimate] | None = None

    def before(self, t_ns: int) -> None:
        """Call before fusing a message stamped ``t_ns``."""
        if self.pending is not None and t_ns != self.pending[0].t_ns:
            self.flush()

    def after(self, m: Measurement, est: TrackEstimate) -> None:
        """Call after fusing message ``m`` (its estimate ``est``)."""
        if est.nis is not None:
            self.out.nis.append((est.nis, est.nis_dof))
        if m.kind == "strings" and not est.refused:
            self.pending = (m, est)

    def flush(self) -> None:
        """Record the pending strings estimate, if any."""
        if self.pending is None:
            return
        ms, es = self.pending
        o = self.out
        o.t_ns.append(ms.t_ns)
        o.means.append(self.tracker.ekf.x.copy())
        o.covs.append(self.tracker.ekf.P.copy())
        o.rejected.append(es.rejected)
        o.innovations.append(es.innovations)
        o.predicted.append(es.predicted)
        o.measured.append({k: v for k, v in ms.readings.items() if np.isfinite(v)})
        self.pending = None


def run_tracker(robot: Robot, rec: Recording, motion: str = "random_walk", gate: float | None = 0.9999,
                iterations: int = 1, tendon_bias: bool = False,
                progress: Callable[[int, int], None] | None = None) -> RunResult:
    """Replay a recording through a :class:`Tracker`; one estimate per strings message
    (see :class:`EstimateRecorder` for messages that share a stamp)."""
    tr = Tracker(robot, motion=motion, tendon_bias=tendon_bias, gate=gate, iterations=iterations)
    out = RunResult("ekf", [], [], [], tr.layout.n_q, tr.layout.names)
    recorder = EstimateRecorder(out, tr)
    t0 = time.perf_counter()
    n = len(rec.measurements)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for i, m in enumerate(rec.measurements):
            recorder.before(m.t_ns)
            est = tr.update(m.t_ns, strings=m.readings if m.kind == "strings" else None,
                            joints=m.readings if m.kind == "joints" else None)
            recorder.after(m, est)
            if progress and (i % 200 == 0 or i == n - 1):
                progress(i + 1, n)
    recorder.flush()
    out.elapsed_s = time.perf_counter() - t0
    out.counts = dict(tr.counts)
    return out


def to_estimates(robot: Robot, res: RunResult, points_per_segment: int = 21) -> list[Estimate]:
    """Tip pose and covariance, backbone frames and covariances for every estimate."""
    out = []
    n = res.n_q
    for t, x, P in zip(res.t_ns, res.means, res.covs):
        T, C = tip_with_covariance(robot, x[:n], P[:n, :n])
        F, Fc = backbone_with_covariance(robot, x[:n], P[:n, :n], points_per_segment)
        out.append(Estimate(t, x, P, T, C, F, Fc))
    return out


def nis_statistics(nis: list[tuple[float, int]]) -> dict[str, float]:
    """Mean NIS per degree of freedom with its 95% band, and the fraction above the 97.5% quantile."""
    if not nis:
        return {"count": 0}
    d2 = np.array([a for a, _ in nis])
    dof = np.array([b for _, b in nis])
    total = int(dof.sum())
    lo, hi = chi2.ppf([0.025, 0.975], total) / total
    above = float(np.mean(d2 > chi2.ppf(0.975, dof)))
    return {"count": len(nis), "mean_per_dof": float(d2.sum() / total), "band_lo": float(lo),
            "band_hi": float(hi), "fraction_above_97.5": above}


def summary_text(res: RunResult, rec: Recording, extra: list[str] | None = None) -> str:
    """A one-screen summary of a run."""
    st = nis_statistics(res.nis)
    c = res.counts
    lines = [f"{res.method}: {len(res.t_ns)} estimates from {len(rec.measurements)} messages "
             f"({len(rec.strings)} strings) in {res.elapsed_s:.2f} s "
             f"({len(rec.measurements) / max(res.elapsed_s, 1e-9):.0f} messages/s)",
             f"  state size {len(res.state_names)}"]
    for k, v in res.info.items():
        lines.append(f"  {k}: {v}")
    if st.get("count") and res.method.startswith("ekf"):
        ok = st["band_lo"] <= st["mean_per_dof"] <= st["band_hi"]
        lines.append(f"  NIS per dof {st['mean_per_dof']:.3f} (95% band {st['band_lo']:.3f}..{st['band_hi']:.3f}"
                     f"{', inside' if ok else ', OUTSIDE'}); {100 * st['fraction_above_97.5']:.1f}% of "
                     f"{st['count']} above their 97.5% quantile")
    if c:
        lines.append("  readings: " + ", ".join(f"{k} {v}" for k, v in c.items()))
    if rec.unknown_names:
        lines.append("  ignored unknown names: " + ", ".join(f"{k} ({v})" for k, v in sorted(rec.unknown_names.items())))
    lines += extra or []
    return "\n".join(lines)


def run_static(robot: Robot, rec: Recording, prior: bool = True,
               progress: Callable[[int, int], None] | None = None) -> RunResult:
    """The seed's baseline: a per-sample Gauss–Newton solve of ``l(c) = l*`` (:func:`solve_shape`).

    Each strings message is solved with the joints message nearest in time (encoders and tendons)
    and the prior, warm-started from the previous solution; no motion model links the samples.
    """
    from .models import StateLayout
    from .static import solve_shape
    layout = StateLayout(robot)
    out = RunResult("static", [], [], [], layout.n_q, layout.names)
    t0 = time.perf_counter()
    joints = [m for m in rec.measurements if m.kind == "joints"]
    tj = np.array([m.t_ns for m in joints], dtype=np.int64)
    x = None
    strings = rec.strings
    n = len(strings)
    iters = 0
    for i, m in enumerate(strings):
        latest: dict[str, float] = {}
        if len(tj):  # the joints message nearest in time
            j = int(np.searchsorted(tj, m.t_ns))
            if j == len(tj) or (j > 0 and m.t_ns - tj[j - 1] <= tj[j] - m.t_ns):
                j -= 1
            latest = joints[max(j, 0)].readings
        sol = solve_shape(robot, {**latest, **m.readings}, prior=prior, x0=x)
        x = sol.mean
        iters += sol.iterations
        out.t_ns.append(m.t_ns)
        out.means.append(sol.mean)
        out.covs.append(sol.cov)
        w = sol.whitened_residual
        out.nis.append((float(w @ w), len(w)))
        if progress and (i % 200 == 0 or i == n - 1):
            progress(i + 1, n)
    out.elapsed_s = time.perf_counter() - t0
    out.info = {"Gauss-Newton iterations": f"{iters / max(len(out.t_ns), 1):.1f} per sample"}
    return out
