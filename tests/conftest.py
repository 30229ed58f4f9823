from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from iscr_fusion.robot import Robot

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = ROOT / "datasets" / "robots"


@pytest.fixture(scope="session")
def iscr() -> Robot:
    return Robot.from_yaml(ROBOTS / "iscr.yaml")


@pytest.fixture(scope="session")
def single() -> Robot:
    return Robot.from_yaml(ROBOTS / "single_segment.yaml")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    """Frobenius-norm relative error ||a - b|| / max(||b||, tiny)."""
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def tame_description() -> dict:
    """The default robot with priors and process rates that keep random shapes moderate."""
    import yaml
    d = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())
    for e in d["chain"]:
        if e["type"] == "continuum":
            e["prior_sigma"] = [3.0, 3.0, 1.0]
            e["process_sigma"] = [1.0, 1.0, 0.3]
        else:
            e["prior_sigma"] = 0.5
            e["process_sigma"] = 0.2
    return d


@pytest.fixture(scope="session")
def tame() -> Robot:
    return Robot.from_dict(tame_description())


def matched_recording(robot: Robot, steps: int, dt: float, seed: int, motion: str = "random_walk"):
    """Truth drawn from the estimators' own prior and process model, readings from their own
    measurement model with the described noise: the 'model matches' case."""
    from iscr_fusion.models import SensorSuite, StateLayout
    rng = np.random.default_rng(seed)
    layout = StateLayout(robot, motion=motion)
    suite = SensorSuite(layout)
    _, P0 = layout.prior()
    x = rng.multivariate_normal(np.zeros(layout.size), P0)
    sig = {n: s for m in suite.models for n, s in zip(m.names, m.sigma)}
    xs, zs, ts = [], [], []
    for k in range(steps):
        if k:
            F, Q = layout.process(dt)
            x = F @ x + rng.multivariate_normal(np.zeros(layout.size), Q)
        z = suite.predict(x)
        xs.append(x.copy())
        zs.append({n: v + rng.normal() * sig[n] for n, v in z.items()})
        ts.append(int(round(k * dt * 1e9)))
    return np.array(xs), zs, ts


def chi2_band(total_dof: int, count: int) -> tuple[float, float]:
    """95% band of the mean of ``count`` chi-square samples with ``total_dof`` degrees in all, per dof."""
    from scipy.stats import chi2
    lo, hi = chi2.ppf([0.025, 0.975], total_dof)
    return lo / total_dof, hi / total_dof
