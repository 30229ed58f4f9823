"""Kinematics speed: microseconds per call, best of many batches (``python benchmarks/bench_kinematics.py``).

Measures, side by side in one run:
- readings + Jacobian of one segment with 8 strings, modes [3, 3, 1] (single_segment.yaml);
- the backbone of 21 frames of that segment, with and without body Jacobians;
- tip + tip Jacobian of the default robot (iscr.yaml), and the tip alone;
- the default robot's backbone (2 x 21 frames) with position Jacobians, one state, and per state
  in a batch of 256 (how estimates are propagated for the output bags).
The compiled kernel's first-run compile time and warm cache load are in ``bench_commands.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best_us, emit, row

from iscr_fusion.kinematics.robot import Robot

ROBOTS = Path(__file__).resolve().parents[1] / "datasets" / "robots"


def measure() -> list[dict]:
    rng = np.random.default_rng(0)
    single = Robot.from_yaml(ROBOTS / "single_segment.yaml")
    iscr = Robot.from_yaml(ROBOTS / "iscr.yaml")
    seg = single.segment("seg1")
    c = rng.normal(scale=4.0, size=seg.n_coeffs)
    x = rng.normal(scale=0.5, size=iscr.state_size)
    s21 = np.linspace(0, seg.length, 21)
    X = rng.normal(scale=0.5, size=(256, iscr.state_size))
    batched = False
    try:  # a batch of states in one call (this tree); else one state at a time
        iscr.backbone_and_jacobians(X[:2], 21)
        batched = np.asarray(iscr.backbone_and_jacobians(X[:2], 21)[0]).ndim == 4
    except Exception:
        batched = False

    def backbone_batch() -> None:
        if batched:
            iscr.backbone_and_jacobians(X, 21)
        else:
            for xx in X:
                iscr.backbone_and_jacobians(xx, 21)

    return [
        row("kin.readings", "kinematics", "segment readings + Jacobian (8 strings, modes [3,3,1])",
            best_us(lambda: seg.strings.readings_and_jacobian(c)), "us", "< 30"),
        row("kin.backbone1", "kinematics", "segment backbone, 21 frames", best_us(lambda: seg.frames(c, s21)), "us"),
        row("kin.backbone1J", "kinematics", "segment backbone, 21 frames + body Jacobians",
            best_us(lambda: seg.frames_and_jacobians(c, s21)), "us"),
        row("kin.tip", "kinematics", "default robot tip", best_us(lambda: iscr.tip(x)), "us"),
        row("kin.tipJ", "kinematics", "default robot tip + tip Jacobian", best_us(lambda: iscr.tip_and_jacobian(x)),
            "us", "< 100"),
        row("kin.backbone", "kinematics", "default robot backbone (2 x 21 frames) + position Jacobians",
            best_us(lambda: iscr.backbone_and_jacobians(x, 21)), "us"),
        row("kin.backbone_batch", "kinematics", "  the same per state, 256 states" + (" in one call" if batched else
                                                                                   " (one call each)"),
            best_us(backbone_batch, repeat=5, number=2) / len(X), "us"),
    ]


if __name__ == "__main__":
    emit(measure(), "kinematics (us per call, best batch)")
