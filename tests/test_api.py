"""The public API names that users' scripts call, exercised as in the README example."""
from __future__ import annotations

import numpy as np

import iscr_fusion as isf
from helpers import ROBOTS


def test_readme_example_runs():
    robot = isf.Robot.from_yaml(ROBOTS / "iscr.yaml")
    x = robot.zero_state()
    x[robot.slices["seg1"]] = [4.0, 0.0, 0.0, 0.0, 0.0]
    T, J = robot.tip_and_jacobian(x)
    assert T.shape == (4, 4) and J.shape == (6, robot.state_size)
    assert np.allclose(robot.tip_jacobian(x), J) and np.allclose(robot.tip(x), T)
    assert robot.backbone(x, points_per_segment=21).shape == (42, 4, 4)
    seg = robot.segment("seg1")
    c = x[robot.slices["seg1"]]
    assert seg.string_readings(c).shape == (4,) and seg.string_lengths(c).shape == (4,)
    assert seg.string_jacobian(c).shape == (4, 5) and seg.tendon_jacobian(c).shape == (4, 5)
    assert seg.tendon_readings(c).shape == (4,) and seg.tendon_lengths(c).shape == (4,)
    assert seg.frames(c, [0.0, 0.1, 0.25]).shape == (3, 4, 4)
    readings = isf.SensorSuite(isf.StateLayout(robot)).predict(x)
    sol = isf.solve_shape(robot, readings)
    assert sol.converged and abs(sol.mean[robot.slices["seg1"].start] - 4.0) < 1e-2
    tracker = isf.Tracker(robot, motion="constant_velocity")
    est = tracker.update(0, strings={"seg1/s1": 0.0012}, joints={"j1": 0.1})
    assert est.t_ns == 0 and est.tip_cov.shape == (6, 6) and est.nis is not None and est.rejected == []
    frames, covs = est.backbone(5)
    assert frames.shape == (10, 4, 4) and covs.shape == (10, 3, 3)
    assert robot.state_names[0] == "j1" and robot.state_size == 13
    assert isf.Robot.from_dict(robot.description).state_size == 13
