"""Processes of the ROS tests: each test gets its own ROS_DOMAIN_ID, discovery on localhost only."""
from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import _LEFTOVER

HERE = Path(__file__).resolve().parent
TOOL = HERE / "rostool.py"
_domains = itertools.count()


def domain_id() -> int:
    """A ROS_DOMAIN_ID in 20..99 (safe range), different for each test of this run."""
    return 20 + (os.getpid() * 7 + next(_domains)) % 80


@pytest.fixture
def ros_env(tmp_path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "ROS_LOCALHOST_ONLY")}
    log = tmp_path / "ros_log"
    log.mkdir()
    env.update(ROS_DOMAIN_ID=str(domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_LOG_DIR=str(log),
               PYTHONUNBUFFERED="1", MPLBACKEND="Agg")
    return env


class Procs:
    """Started processes, ended (SIGTERM, then SIGKILL) at the end of the test if still running."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.procs: list[subprocess.Popen] = []

    def start(self, *args: str, stdin: int | None = subprocess.DEVNULL) -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, *args], env=self.env, stdin=stdin, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE)
        self.procs.append(p)
        return p

    def cli(self, *args: str, **kw) -> subprocess.Popen:
        return self.start("-m", "iscr_fusion", *args, **kw)

    def tool(self, *args: str, **kw) -> subprocess.Popen:
        return self.start(str(TOOL), *args, **kw)

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            for s in (p.stdout, p.stderr, p.stdin):
                if s is not None and not s.closed:
                    _LEFTOVER.pop(s.fileno(), None)  # wait_for_line's buffer of this descriptor
                    s.close()


@pytest.fixture
def procs(ros_env):
    pytest.importorskip("rclpy")
    p = Procs(ros_env)
    yield p
    p.close()
