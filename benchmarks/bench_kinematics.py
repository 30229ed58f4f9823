"""Kinematics speed: microseconds per call, median of many (``python benchmarks/bench_kinematics.py``).

Measures, side by side in one run:
- readings + Jacobian of one segment with 8 strings, modes [3, 3, 1] (single_segment.yaml);
- the backbone of 21 frames of that segment;
- tip + tip Jacobian of the default robot (iscr.yaml), and the tip alone.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import median_us

from iscr_fusion.kinematics.robot import Robot

ROBOTS = Path(__file__).resolve().parents[1] / "datasets" / "robots"


def main() -> None:
    rng = np.random.default_rng(0)
    single = Robot.from_yaml(ROBOTS / "single_segment.yaml")
    iscr = Robot.from_yaml(ROBOTS / "iscr.yaml")
    seg = single.segment("seg1")
    c = rng.normal(scale=4.0, size=seg.n_coeffs)
    x = rng.normal(scale=0.5, size=iscr.state_size)
    rows = [
        ("segment readings + Jacobian (8 strings, modes [3,3,1])", lambda: seg.strings.readings_and_jacobian(c), 30.0),
        ("segment readings only", lambda: seg.strings.readings(c), None),
        ("segment backbone, 21 frames", lambda: seg.frames(c, np.linspace(0, seg.length, 21)), None),
        ("segment backbone, 21 frames + body Jacobians",
         lambda: seg.frames_and_jacobians(c, np.linspace(0, seg.length, 21)), None),
        ("default robot tip", lambda: iscr.tip(x), None),
        ("default robot tip + tip Jacobian", lambda: iscr.tip_and_jacobian(x), 150.0),
        ("default robot backbone (2 x 21 frames) + position Jacobians",
         lambda: iscr.backbone_and_jacobians(x, 21), None),
    ]
    print(f"{'what':62s} {'us/call':>9s} {'aim':>7s}")
    for name, fn, aim in rows:
        t = median_us(fn)
        print(f"{name:62s} {t:9.1f} {f'< {aim:g}' if aim else '':>7s}")


if __name__ == "__main__":
    main()
