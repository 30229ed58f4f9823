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


# ----------------------------------------------------------------------------- no process outlives the tests

def pytest_configure(config) -> None:
    import children
    config._iscr_subreaper = children.become_subreaper()


def pytest_sessionfinish(session, exitstatus) -> None:
    """Every process a test started has ended when the session does (``make test`` stops every
    process it starts): a leftover is reported, killed, and fails the run."""
    import children
    if not getattr(session.config, "_iscr_subreaper", False) or hasattr(session.config, "workerinput"):
        return
    left = children.leftovers()
    if left:
        children.kill_all([p for p, _ in left])
        lines = "\n".join(f"  pid {p}: {cmd}" for p, cmd in left)
        session.config.get_terminal_writer().line(
            f"\nprocesses left running by the tests (now killed):\n{lines}", red=True)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
