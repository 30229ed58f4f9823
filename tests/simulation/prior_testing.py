"""Cosserat-truth recordings under loads of the mechanics prior's kinds, and the tip figures of an
estimator on them (tests/simulation/test_prior.py, benchmarks/bench_prior.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from iscr_fusion._typing import Array
from iscr_fusion.estimation.online import OnlineSession
from iscr_fusion.estimation.propagate import to_estimates
from iscr_fusion.estimation.smoother import Smoother
from iscr_fusion.estimation.types import Measurement, RunResult
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.cosserat import path_lengths, stiffness
from iscr_fusion.simulation.loads import LoadedRod, Loads
from iscr_fusion.simulation.prior import PROBE, lateral_deflection, robot_length

KINDS = ("distributed", "mid_force", "tip_moment")
RATE_HZ = 10.0


@dataclass
class Recording:
    measurements: list[Measurement]
    tip: Array  # (T, 4, 4) truth
    t_ns: list[int]


def loaded_recording(robot: Robot, kind: str, seed: int, samples: int = 30, deflection: float = 0.3) -> Recording:
    """``samples`` strings (and tendons) messages at 10 Hz of the rod under one load of ``kind``
    (a random lateral direction) ramped up over the first half and held, lateral tip deflection
    about ``deflection`` of the robot's length at full load (linear probe), readings with noise."""
    rng = np.random.default_rng(seed)
    seg = robot.segments[-1]
    EI, L = float(stiffness(seg)[0][0]), seg.length
    phi = rng.uniform(0, 2 * np.pi)
    lateral = np.array([np.cos(phi), np.sin(phi), 0.0])
    one = Loads.zeros(robot, 1, 1)
    if kind == "distributed":
        one.distributed[0, -1] = lateral * EI / L**3
    elif kind == "mid_force":
        one.point_force[0, 0] = lateral * EI / L**2
        one.point_segment[0, 0] = len(robot.segments) - 1
        one.point_s[0, 0] = 0.5 * L
    elif kind == "tip_moment":
        one.tip_moment[0] = (np.cross([0.0, 0.0, 1.0], lateral) + rng.uniform(-0.3, 0.3) * np.array([0, 0, 1.0])) \
            * EI / L
    else:
        raise ValueError(kind)
    rod = LoadedRod(robot)
    lin = lateral_deflection(robot, rod.solve(one.scaled(PROBE), continuation=(1.0,)).tip[:, :3, 3])[0] / PROBE
    scale = deflection * robot_length(robot) / lin
    t = np.arange(samples) / RATE_HZ
    ramp = 0.5 - 0.5 * np.cos(np.pi * np.clip(t / (0.5 * t[-1]), 0.0, 1.0))
    loads = one.take(np.zeros(samples, dtype=int)).scaled(scale * ramp)
    sol = rod.solve(loads)
    assert sol.converged.all()
    ms: list[Measurement] = []
    zs: dict[str, Array] = {}
    sig: dict[str, float] = {}
    for sg, s, u, v in zip(robot.segments, sol.s, sol.u, sol.v):
        straight = np.zeros((1,) + u.shape[1:])
        e3 = np.broadcast_to([0.0, 0.0, 1.0], straight.shape)
        for kind_ in ("strings", "tendons"):
            ps = sg.strings if kind_ == "strings" else sg.tendons
            if not len(ps):
                continue
            z = path_lengths(sg, kind_, s, u, v) - path_lengths(sg, kind_, s, straight, e3)
            for i, p in enumerate(ps.paths):
                zs[p.name] = z[:, i]
                sig[p.name] = float(p.sigma)
    t_ns = [int(round(k * 1e9 / RATE_HZ)) for k in range(samples)]
    for k, tk in enumerate(t_ns):
        noisy = {n: float(z[k] + rng.normal() * sig[n]) for n, z in zs.items()}
        ms.append(Measurement(tk, "strings", {n: v for n, v in noisy.items() if n in robot.string_names}))
        if robot.tendon_names:
            ms.append(Measurement(tk, "joints", {n: v for n, v in noisy.items() if n in robot.tendon_names}))
    return Recording(ms, sol.tip, t_ns)


@dataclass
class TipFigures:
    error_mm: float     # mean tip position error
    nees: float         # mean tip position NEES (3 ideal)
    coverage: float     # fraction inside the 95% (2-sigma) bound


def tip_figures(robot: Robot, res: RunResult, rec: Recording, skip_s: float = 1.0) -> TipFigures:
    """Tip position error, NEES and 95% coverage of a run against the truth, after ``skip_s``."""
    est = to_estimates(robot, res)
    by_t = {e.t_ns: e for e in est}
    bound = float(chi2.ppf(0.95, 3))
    err, nees = [], []
    for k, t in enumerate(rec.t_ns):
        if t * 1e-9 < skip_s or t not in by_t:
            continue
        e = by_t[t]
        d = rec.tip[k, :3, 3] - e.tip[:3, 3]
        err.append(float(np.linalg.norm(d)))
        nees.append(float(d @ np.linalg.solve(e.tip_cov[:3, :3], d)))
    n = np.array(nees)
    return TipFigures(1e3 * float(np.mean(err)), float(n.mean()), float(np.mean(n <= bound)))


def run_ekf(robot: Robot, rec: Recording) -> RunResult:
    """The EKF (the one online session) over a recording, every estimate kept."""
    s = OnlineSession(robot, keep=True)
    for _ in s.run(rec.measurements):
        pass
    return s.result


def run_smoother(robot: Robot, rec: Recording) -> RunResult:
    """The factor-graph smoother over a recording."""
    return Smoother(robot).smooth(rec.measurements)


def tuned(robot: Robot, rec: Recording) -> Robot:
    """The robot with the noise tuned on the recording (``iscr-fusion tune``, no truth)."""
    from iscr_fusion.estimation.tune import tune
    return tune(robot, rec.measurements).tuned_robot


ESTIMATORS = {"EKF": run_ekf, "smoother": run_smoother}
