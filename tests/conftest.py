from __future__ import annotations

import numpy as np
import pytest

from helpers import ROBOTS, tame_description
from iscr_fusion.kinematics.robot import Robot


@pytest.fixture(scope="session")
def iscr() -> Robot:
    return Robot.from_yaml(ROBOTS / "iscr.yaml")


@pytest.fixture(scope="session")
def single() -> Robot:
    return Robot.from_yaml(ROBOTS / "single_segment.yaml")


@pytest.fixture(scope="session")
def tame() -> Robot:
    return Robot.from_dict(tame_description())


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
