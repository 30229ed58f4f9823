"""Observability analysis and the 'analyze' command."""
from __future__ import annotations

import numpy as np

from helpers import ROBOTS
from iscr_fusion.cli import main
from iscr_fusion.evaluation.observability import analyze_robot, segment_observability
from iscr_fusion.kinematics.robot import Robot


def one_segment(strings):
    return Robot.from_dict({"name": "t", "chain": [{"type": "continuum", "name": "s", "length": 0.25,
                                                    "modes": [3, 3, 1], "strings": strings}]})


PARALLEL = [{"name": f"p{i}", "routing": "parallel", "radius": 0.01, "phase_deg": 90 * i, "sigma": 1e-4}
            for i in range(4)]


def test_parallel_full_length_strings_leave_higher_modes_and_torsion_unobservable():
    rep = segment_observability(one_segment(PARALLEL).segment("s"))
    assert rep.rank == 2  # only the integrated curvature in x and y
    for nm in ["s/cx1", "s/cx2", "s/cy1", "s/cy2", "s/cz0"]:
        assert nm in rep.unobservable
    assert "s/cx0" not in rep.unobservable and "s/cy0" not in rep.unobservable
    text = analyze_robot(one_segment(PARALLEL), samples=3).format()
    assert "WARNING: unobservable" in text and "s/cz0" in text and "unobs." in text


def test_helical_and_mid_length_strings_fix_it():
    extra = [{"name": "h1", "routing": "helical", "radius": 0.01, "phase_deg": 45, "turns": 1.0, "sigma": 1e-4},
             {"name": "h2", "routing": "helical", "radius": 0.01, "phase_deg": 225, "turns": 1.0, "sigma": 1e-4},
             {"name": "m1", "routing": "parallel", "radius": 0.01, "phase_deg": 135, "end": 0.0625, "sigma": 1e-4},
             {"name": "m2", "routing": "parallel", "radius": 0.01, "phase_deg": 315, "end": 0.1875, "sigma": 1e-4}]
    halves = [dict(p, end=0.125) if i >= 2 else p for i, p in enumerate(PARALLEL)]
    rep = segment_observability(one_segment(halves + extra).segment("s"))
    assert rep.rank == 7 and rep.unobservable == [] and np.isfinite(rep.condition)
    report = analyze_robot(one_segment(halves + extra), samples=3)
    assert np.isfinite(report.segments[0].tip_std_mm["strings alone"])
    assert "every mode is observable" in report.format()


def test_tip_std_falls_with_more_sensors(iscr):
    rep = analyze_robot(iscr, samples=4)
    for s in rep.segments:
        a = s.tip_std_mm["strings + tendons + encoders"]
        b = s.tip_std_mm["all sensors + prior"]
        assert np.isfinite(a) and b <= a
    assert rep.robot_tip_std_mm["strings alone"] == float("inf")  # joints are not seen by strings


def test_analyze_cli(capsys, tmp_path):
    assert main(["analyze", "--robot", str(ROBOTS / "single_segment.yaml"), "--samples", "2"]) == 0
    out = capsys.readouterr().out
    assert "singular values" in out and "rank 7/7" in out
    bad = tmp_path / "bad.yaml"
    bad.write_text("chain:\n  - {type: continuum, name: s, length: -1, modes: [1, 1, 1]}\n")
    assert main(["analyze", "--robot", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "length: must be > 0" in err
