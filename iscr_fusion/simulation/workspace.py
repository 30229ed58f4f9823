"""Workspace shapes of a scenario (``iscr-fusion design --workspace SCENARIO``).

The scenario's motion is sampled at ``count`` times evenly spaced over its duration (the middle
of ``count`` equal intervals).  At each, the quasi-static Cosserat rod (:mod:`iscr_fusion.simulation.cosserat`)
under the scenario's tendon tensions and tip loads gives the truth curvature ``u(s)`` of every
segment, and the robot state is its modal projection: the joints from the scenario, and per
segment the coefficients ``c`` minimising ``int_0^L |B(s) c - u(s)|^2 ds`` (trapezoidal weights on
the rod's nodes), i.e. the modal shape closest to the rod's.  The modal model is inextensible;
the rod's mean axial strain ``mean_s(v_z - 1)`` of every segment at every sample is returned too
(:class:`Workspace`), for designs that guard against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._typing import Array
from ..errors import ScenarioError
from ..kinematics.basis import curvature_basis
from ..kinematics.robot import Robot
from .cosserat import CosseratRobot
from .scenario import Scenario

DEFAULT_DURATION_S = 10.0
"""Sampled seconds of a scenario that gives no duration (as ``iscr-fusion simulate``)."""
ROD_STEPS = 50
"""RK4 steps per segment of the Cosserat solves."""


@dataclass
class Workspace:
    """Robot states along a scenario and, per segment name, the rod's mean axial strain at each (-)."""

    states: list[Array]
    axial_strain: dict[str, Array] = field(default_factory=dict)


def scenario_states(robot: Robot, scenario: Scenario, count: int, duration: float | None = None) -> list[Array]:
    """``count`` robot states along the scenario's motion (module docstring)."""
    return scenario_workspace(robot, scenario, count, duration).states


def scenario_workspace(robot: Robot, scenario: Scenario, count: int, duration: float | None = None) -> Workspace:
    """The states and axial strains of ``count`` samples of the scenario's motion (module docstring);
    samples where the rod does not converge are left out.

    Raises ``ScenarioError`` when ``count < 1`` or when the rod does not converge at any sample.
    """
    if count < 1:
        raise ScenarioError(f"scenario {scenario.name}: needs at least one workspace shape, got {count}")
    T = duration or scenario.duration or DEFAULT_DURATION_S
    t = (np.arange(count) + 0.5) * T / count
    joint_names = [j.name for j in robot.joints]
    tendon_names = [p.name for s in robot.segments for p in s.tendons.paths]
    joints = scenario.joints_at(joint_names, t) if joint_names else np.zeros((count, 0))
    tens = scenario.tensions_at(tendon_names, t) if tendon_names else np.zeros((count, 0))
    sol = CosseratRobot(robot, steps=ROD_STEPS).solve(joints, tens, scenario.force_at(t), scenario.moment_at(t))
    x = np.zeros((count, robot.state_size))
    for j, name in enumerate(joint_names):
        x[:, robot.slices[name].start] = joints[:, j]
    strain = {}
    for seg, s, u, v in zip(robot.segments, sol.s, sol.u, sol.v):
        B = curvature_basis(s, seg.length, seg.modes)  # (K, 3, n_c)
        w = np.full(len(s), s[1] - s[0])  # trapezoidal weights on the rod's even nodes
        w[0] = w[-1] = (s[1] - s[0]) / 2
        A = (np.sqrt(w)[:, None, None] * B).reshape(-1, seg.n_coeffs)
        rhs = (np.sqrt(w)[None, :, None] * u).reshape(count, -1)
        x[:, robot.slices[seg.name]] = np.linalg.lstsq(A, rhs.T, rcond=None)[0].T
        strain[seg.name] = (v[..., 2] - 1.0) @ w / seg.length
    keep = np.asarray(sol.converged, dtype=bool)
    if not keep.any():
        raise ScenarioError(f"scenario {scenario.name}: the Cosserat rod did not converge at any workspace sample")
    return Workspace([x[k] for k in range(count) if keep[k]], {n: e[keep] for n, e in strain.items()})
