"""Glue between recordings, estimators and outputs, shared by ``track``, ``smooth`` and ``demo``."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from .bag import Estimate, Recording
from .propagate import backbone_with_covariance, tip_with_covariance
from .robot import Robot
from .tracker import Tracker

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


def run_tracker(robot: Robot, rec: Recording, motion: str = "random_walk", gate: float | None = 0.9999,
                iterations: int = 1, tendon_bias: bool = False,
                progress: Callable[[int, int], None] | None = None) -> RunResult:
    """Replay a recording through a :class:`Tracker`; one estimate per strings message."""
    tr = Tracker(robot, motion=motion, tendon_bias=tendon_bias, gate=gate, iterations=iterations)
    out = RunResult("ekf", [], [], [], tr.layout.n_q, tr.layout.names)
    t0 = time.perf_counter()
    n = len(rec.measurements)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for i, m in enumerate(rec.measurements):
            est = tr.update(m.t_ns, strings=m.readings if m.kind == "strings" else None,
                            joints=m.readings if m.kind == "joints" else None)
            if est.nis is not None:
                out.nis.append((est.nis, est.nis_dof))
            if m.kind == "strings" and not est.refused:
                out.t_ns.append(m.t_ns)
                out.means.append(est.mean)
                out.covs.append(est.cov)
                out.rejected.append(est.rejected)
                out.innovations.append(est.innovations)
                out.predicted.append(est.predicted)
                out.measured.append(dict(m.readings))
            if progress and (i % 200 == 0 or i == n - 1):
                progress(i + 1, n)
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
    if st.get("count"):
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
