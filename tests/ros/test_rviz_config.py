"""The shipped RViz configuration shows the node's topics with QoS that match its publishers."""
from __future__ import annotations

import yaml

from helpers import ROBOT
from iscr_fusion.conventions import EST_BACKBONE, EST_TIP, ROBOT_DESCRIPTION
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.resources import rviz_config


def test_rviz_config_matches_the_node():
    cfg = yaml.safe_load(rviz_config().read_text())
    vm = cfg["Visualization Manager"]
    assert vm["Global Options"]["Fixed Frame"] == Robot.from_yaml(ROBOT).base_frame
    displays = {d["Class"].split("/")[-1]: d for d in vm["Displays"]}
    assert {"RobotModel", "TF", "MarkerArray", "PoseWithCovariance", "PoseArray"} <= set(displays)
    rm = displays["RobotModel"]
    assert rm["Description Source"] == "Topic" and rm["Description Topic"]["Value"] == ROBOT_DESCRIPTION
    assert rm["Description Topic"]["Durability Policy"] == "Transient Local"  # the node's /robot_description is latched
    assert displays["MarkerArray"]["Topic"]["Value"] == "/iscr/estimate/markers"
    assert displays["PoseWithCovariance"]["Topic"]["Value"] == EST_TIP
    assert displays["PoseArray"]["Topic"]["Value"] == EST_BACKBONE
    for d in displays.values():
        if "Topic" in d:
            assert d["Topic"]["Reliability Policy"] == "Reliable" and d["Topic"]["Durability Policy"] == "Volatile"
