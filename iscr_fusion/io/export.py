"""An estimate bag as text for other tools (``iscr-fusion export``): TUM trajectories and CSV tables.

* **TUM** (evo, the TUM RGB-D tools): one line per estimate,
  ``t tx ty tz qx qy qz qw``: the stamp [s] (9 decimals, the stamp's nanoseconds exactly), the tip
  position [m] and orientation quaternion in the base frame.  ``evo_traj tum FILE`` and
  ``evo_ape tum REF FILE`` read it.
* **CSV** (spreadsheets, pandas): a header row, then one row per estimate: ``t_s``, the tip pose
  as in TUM, the tip position standard deviations ``tip_sx, tip_sy, tip_sz`` [m] (square roots of
  the diagonal of the covariance's position block), then the backbone points
  ``p{i}_x, p{i}_y, p{i}_z`` [m] of every backbone frame ``i`` from the base to the tip.
"""

from __future__ import annotations

import numpy as np

from ..conventions import EXPORT_FORMATS as FORMATS
from ..estimation.types import EstimateTrack
from . import wire

__all__ = ["FORMATS", "csv_text", "tum_text"]


def _stamp(t_ns: int) -> str:
    return f"{t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d}"


def _row(values: np.ndarray) -> str:
    return " ".join(f"{v:.9g}" for v in values.tolist())


def tum_text(track: EstimateTrack) -> str:
    """The tip trajectory of ``track`` in the TUM format (module docstring)."""
    rows = wire.matrices_to_poses(np.asarray(track.tip).reshape(-1, 4, 4))
    return "".join(f"{_stamp(int(t))} {_row(r)}\n" for t, r in zip(track.t_ns.tolist(), rows))


def csv_text(track: EstimateTrack) -> str:
    """The tip, its position standard deviations and the backbone points of ``track`` as CSV (module docstring)."""
    n = len(track.backbone[0]) if track.backbone else 0
    head = ["t_s", "tip_x", "tip_y", "tip_z", "tip_qx", "tip_qy", "tip_qz", "tip_qw", "tip_sx", "tip_sy", "tip_sz"]
    head += [f"p{i}_{a}" for i in range(n) for a in "xyz"]
    lines = [",".join(head)]
    rows = wire.matrices_to_poses(np.asarray(track.tip).reshape(-1, 4, 4))
    sd = np.sqrt(np.clip(np.diagonal(np.asarray(track.tip_cov)[:, :3, :3], axis1=1, axis2=2), 0.0, None)) \
        if len(track.t_ns) else np.zeros((0, 3))
    for k, t in enumerate(track.t_ns.tolist()):
        pts = np.asarray(track.backbone[k])[:, :3, 3].ravel() if k < len(track.backbone) else np.zeros(0)
        if len(pts) != 3 * n:  # a backbone of another length than the first: blank cells
            cells = [""] * (3 * n)
        else:
            cells = [f"{v:.9g}" for v in pts.tolist()]
        lines.append(",".join([_stamp(int(t))] + [f"{v:.9g}" for v in np.r_[rows[k], sd[k]].tolist()] + cells))
    return "\n".join(lines) + "\n"
