"""``iscr-fusion evaluate``: accuracy and consistency of an estimate bag against the truth.

Metrics (units explicit, as in evo's metric objects):

* tip position error ``|p_est - p_true|`` [mm]: mean, RMS, max;
* tip orientation error ``|log(R_true R_est^T)|`` [deg] (the left perturbation of ``datasets/README.md`` section 4);
* backbone shape error along normalised arc length: RMS over time of the position error at each
  estimated backbone frame against the truth interpolated at the same arc length [mm]; for the
  plots (``series``), the arc length [m] along the mean estimated backbone (``backbone_arc_m``) and,
  with the robot description, the RMS error a consistent estimate has there,
  ``sqrt(mean_t tr Sigma_k)`` [mm] (``backbone_sigma_mm``);
* tip NEES: position ``e^T P_pp^-1 e`` (3 dof) and pose (6 dof), averaged over time, with the 95%
  chi-square band of the mean; samples 1 s apart are used for the band (errors are correlated in
  time) while the mean is over every sample;
* coverage of the ``2 sigma`` tip-position ellipsoid (expected ``chi2.cdf(4, 3) = 73.9%``), and of the
  backbone ellipsoids when the robot description is given (their covariances are recomputed from
  the state mean and covariance).

Truth is given as ``t_ns -> pose`` maps (the command line reads them from a simulated bag's
``/iscr/truth/*`` topics); stamps are matched exactly.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.stats import chi2

from .._typing import Array
from ..conventions import TRUTH_FRAMES_PER_SEGMENT
from ..errors import IscrFusionError
from ..estimation.propagate import backbone_with_covariance, backbone_with_covariance_unscented
from ..estimation.types import EstimateTrack
from ..kinematics.lie import so3_log
from ..kinematics.robot import Robot
from .consistency import chi2_band

MAX_GUESSED_SEGMENTS = 8
"""Largest segment count :func:`guess_segments` tries."""

COVERAGE_2SIGMA_3D = float(chi2.cdf(4.0, 3))


@dataclass
class ErrorStats:
    """mean, RMS and max of an error [unit]."""

    unit: str
    mean: float
    rms: float
    max: float

    @classmethod
    def of(cls, e: Array, unit: str) -> ErrorStats:
        e = np.asarray(e, dtype=float)
        return cls(unit, float(e.mean()), float(np.sqrt(np.mean(e**2))), float(e.max()))

    def row(self) -> str:
        """``mean RMS max`` as a table row."""
        return f"{self.mean:9.3f} {self.rms:9.3f} {self.max:9.3f}"


@dataclass
class Evaluation:
    """All metrics of one estimate bag (see the module docstring)."""

    estimates: int
    tip_position: ErrorStats
    tip_orientation: ErrorStats
    backbone_rms_mm: list[float]
    backbone_arc: list[float]
    nees_position: float
    nees_position_band: tuple[float, float]
    nees_pose: float
    nees_pose_band: tuple[float, float]
    coverage_tip_2sigma: float
    coverage_backbone_2sigma: float | None = None
    expected_coverage_2sigma: float = COVERAGE_2SIGMA_3D
    series: dict[str, list[float]] = field(default_factory=dict, repr=False)
    smoothed: Evaluation | None = None
    """The fixed-lag smoother's stream of the same bag (``track --lag``), evaluated the same way."""

    def table(self, name: str = "estimate") -> str:
        """The terminal table."""
        lo, hi = self.nees_position_band
        lo6, hi6 = self.nees_pose_band
        def inside(v: float, a: float, b: float) -> str:
            return "inside" if a <= v <= b else "OUTSIDE"
        rows = [
            f"{name}: {self.estimates} estimates matched to the truth",
            f"  {'metric':34s} {'mean':>9s} {'RMS':>9s} {'max':>9s}",
            f"  {'tip position error [mm]':34s} {self.tip_position.row()}",
            f"  {'tip orientation error [deg]':34s} {self.tip_orientation.row()}",
            f"  backbone RMS error [mm] along arc: base {self.backbone_rms_mm[0]:.3f}, "
            f"middle {self.backbone_rms_mm[len(self.backbone_rms_mm) // 2]:.3f}, tip {self.backbone_rms_mm[-1]:.3f}, "
            f"max {max(self.backbone_rms_mm):.3f}" if self.backbone_rms_mm else "  backbone: no truth backbone",
            f"  tip NEES position {self.nees_position:.3f} (3 dof; 95% band {lo:.2f}..{hi:.2f}, "
            f"{inside(self.nees_position, lo, hi)}); pose {self.nees_pose:.3f} (6 dof; band {lo6:.2f}..{hi6:.2f}, "
            f"{inside(self.nees_pose, lo6, hi6)})",
            f"  2-sigma coverage: tip {100 * self.coverage_tip_2sigma:.1f}%"
            + ("" if self.coverage_backbone_2sigma is None
               else f", backbone {100 * self.coverage_backbone_2sigma:.1f}%")
            + f" (expected {100 * self.expected_coverage_2sigma:.1f}%)",
        ]
        if self.smoothed is not None:
            s = self.smoothed
            tiny = 1e-300
            rows += [s.table(f"{name} (fixed-lag smoothed stream)"),
                     f"  smoothed / EKF: tip position RMS {s.tip_position.rms / max(self.tip_position.rms, tiny):.3f}, "
                     f"orientation RMS {s.tip_orientation.rms / max(self.tip_orientation.rms, tiny):.3f}"]
        return "\n".join(rows)

    def to_json(self) -> str:
        """The metrics as JSON (series left out; a smoothed stream's under ``smoothed``)."""
        d = asdict(self)
        d.pop("series")
        if isinstance(d.get("smoothed"), dict):
            d["smoothed"].pop("series", None)
            d["smoothed"].pop("smoothed", None)
        elif d.get("smoothed") is None:
            d.pop("smoothed", None)
        return json.dumps(d, indent=2)


def _interp_truth(truth: Array, n_seg: int, fractions: Array) -> Array:
    """Truth positions at arc fractions per segment (truth frames evenly spaced per segment)."""
    per = len(truth) // n_seg
    out = []
    for i in range(n_seg):
        P = truth[i * per:(i + 1) * per, :3, 3]
        x = fractions * (per - 1)
        lo = np.clip(np.floor(x).astype(int), 0, per - 2)
        w = (x - lo)[:, None]
        out.append(P[lo] * (1 - w) + P[lo + 1] * w)
    return np.concatenate(out)


def nees(e: Array, P: Array) -> float:
    """``e^T P^-1 e``; with the pseudo-inverse when ``P`` is singular (e.g. a prior-only estimate
    whose tip does not move along some direction), NaN when ``P`` is not finite."""
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(e))):
        return float("nan")
    try:
        return float(e @ np.linalg.solve(P, e))
    except np.linalg.LinAlgError:
        return float(e @ np.linalg.pinv(P, rcond=1e-12, hermitian=True) @ e)


def evaluate_track(track: EstimateTrack, truth_tip: dict[int, Array], truth_backbone: dict[int, Array],
                   robot: Robot | None = None, n_segments: int | None = None,
                   propagation: str = "linear") -> Evaluation:
    """Metrics of estimates against truth poses at the same stamps (``propagation``: how the
    backbone covariances are recomputed from the state, ``linear`` or ``unscented``)."""
    idx = [i for i, t in enumerate(track.t_ns.tolist()) if t in truth_tip]
    if not idx:
        raise IscrFusionError("no estimate shares a stamp with the truth (is it the right truth bag?)")
    t = track.t_ns[idx]
    T = track.tip[idx]
    C = track.tip_cov[idx]
    Tt = np.stack([truth_tip[int(s)] for s in t])
    e_pos = Tt[:, :3, 3] - T[:, :3, 3]
    e_rot = so3_log(Tt[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2))
    pos = np.linalg.norm(e_pos, axis=1)
    ang = np.linalg.norm(e_rot, axis=1)
    nees_p = np.array([nees(e, P[:3, :3]) for e, P in zip(e_pos, C)])
    e6 = np.concatenate([e_pos, e_rot], axis=1)
    nees6 = np.array([nees(e, P) for e, P in zip(e6, C)])
    dt = np.diff(t).mean() * 1e-9 if len(t) > 1 else 1.0
    stride = max(1, int(round(1.0 / max(dt, 1e-9))))
    n_ind = len(nees_p[::stride])
    lo3, hi3 = chi2_band(3 * n_ind)  # band of the mean NEES: 3 (6) times the band per dof
    lo6, hi6 = chi2_band(6 * n_ind)
    band3, band6 = (3 * lo3, 3 * hi3), (6 * lo6, 6 * hi6)
    cover = float(np.mean(nees_p <= 4.0))
    # backbone along arc length
    bb_rms: list[float] = []
    arc: list[float] = []
    cov_bb = None
    extra: dict[str, list[float]] = {}
    have_bb = [i for i in idx if int(track.t_ns[i]) in truth_backbone and i < len(track.backbone)]
    n_seg = n_segments or (len(robot.segments) if robot is not None else None)
    if have_bb and n_seg:
        est_bb = np.stack([track.backbone[i] for i in have_bb])
        per = est_bb.shape[1] // n_seg
        fr = np.linspace(0.0, 1.0, per)
        tru = np.stack([_interp_truth(truth_backbone[int(track.t_ns[i])], n_seg, fr) for i in have_bb])
        err = np.linalg.norm(est_bb[:, :, :3, 3] - tru, axis=2)
        bb_rms = (np.sqrt(np.mean(err**2, axis=0)) * 1e3).tolist()
        arc = np.concatenate([k + fr for k in range(n_seg)]).tolist()
        # arc length [m] along the backbone: the running distance between the mean estimated points
        mean_pts = est_bb[:, :, :3, 3].mean(axis=0)
        extra["backbone_arc_m"] = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(mean_pts, axis=0), axis=1))].tolist()
        if robot is not None and track.mean and len(track.mean) == len(track.t_ns):
            inside = []
            trace = np.zeros(est_bb.shape[1])
            n = robot.state_size
            for j, i in enumerate(have_bb):
                P = track.cov[i][:n, :n]
                if propagation == "unscented":
                    F, Sb = backbone_with_covariance_unscented(robot, track.mean[i][:n], P, per)
                else:
                    F, Sb = backbone_with_covariance(robot, track.mean[i][:n], P, per)
                trace += np.trace(Sb, axis1=1, axis2=2)
                for k in range(F.shape[0]):
                    S = Sb[k]
                    d = tru[j, k] - est_bb[j, k, :3, 3]
                    if np.linalg.norm(d) == 0:
                        inside.append(True)
                        continue
                    inside.append(float(d @ np.linalg.lstsq(S, d, rcond=1e-12)[0]) <= 4.0)
            cov_bb = float(np.mean(inside))
            # a consistent estimate's RMS error at a point is sqrt(E|e|^2) = sqrt(mean over time of tr(Sigma))
            extra["backbone_sigma_mm"] = (np.sqrt(trace / len(have_bb)) * 1e3).tolist()
    series = {"t_s": ((t - t[0]) * 1e-9).tolist(), "tip_error_mm": (pos * 1e3).tolist(),
              "tip_error_xyz_mm": (e_pos * 1e3).tolist(),
              "tip_sigma_xyz_mm": (np.sqrt(np.stack([np.diag(P)[:3] for P in C])) * 1e3).tolist(),
              "nees_position": nees_p.tolist(), **extra}
    return Evaluation(len(idx), ErrorStats.of(pos * 1e3, "mm"), ErrorStats.of(np.rad2deg(ang), "deg"),
                      bb_rms, arc, float(nees_p.mean()), band3, float(nees6.mean()), band6, cover, cov_bb,
                      series=series)


def guess_segments(truth: Array, est: Array) -> int | None:
    """Segments count from frame counts when no description is given (truth 51/segment by default)."""
    for n in range(1, MAX_GUESSED_SEGMENTS + 1):
        if len(truth) % n == 0 and len(est) % n == 0 and len(truth) // n == TRUTH_FRAMES_PER_SEGMENT:
            return n
    return None
