"""The robot descriptions and scenarios shipped inside the package (loaded with importlib.resources).

``datasets/`` at the top of the repository is the source; the package links it as
``iscr_fusion/data`` and the wheel carries the robots and scenarios as package data, so the
defaults work from any folder, editable install or not.
"""

from __future__ import annotations

from importlib.resources import as_file, files
from pathlib import Path

DEFAULT_ROBOT = "iscr"
"""The default robot description (``datasets/robots/iscr.yaml``)."""


def _packaged(kind: str, name: str) -> Path:
    res = files("iscr_fusion") / "data" / kind / f"{name}.yaml"
    with as_file(res) as path:  # a real file for every installed layout this project supports
        return Path(path)


def robot_file(name: str = DEFAULT_ROBOT) -> Path:
    """Path of a shipped robot description (``iscr``, ``single_segment``, ...)."""
    return _packaged("robots", name)


def scenario_file(name: str) -> Path:
    """Path of a shipped scenario (``unloaded_motion``, ``tip_load``, ``contact_pushes``)."""
    return _packaged("scenarios", name)


def rviz_config(ros1: bool = False) -> Path:
    """Path of the shipped RViz 2 configuration (``datasets/iscr.rviz``: ``rviz2 -d PATH``), or with
    ``ros1`` of the ROS 1 one (``datasets/iscr_ros1.rviz``: ``rviz -d PATH``)."""
    with as_file(files("iscr_fusion") / "data" / ("iscr_ros1.rviz" if ros1 else "iscr.rviz")) as path:
        return Path(path)
