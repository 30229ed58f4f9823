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
