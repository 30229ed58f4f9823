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


def test_ros1_rviz_config_shows_an_estimate_bag():
    """The ROS 1 configuration beside it: ROS 1 display classes (rviz/...), the robot_description parameter,
    the topics of an estimate bag, the base frame fixed."""
    from iscr_fusion.conventions import EST_MARKERS
    cfg = yaml.safe_load(rviz_config(ros1=True).read_text())
    vm = cfg["Visualization Manager"]
    assert vm["Global Options"]["Fixed Frame"] == Robot.from_yaml(ROBOT).base_frame
    displays = {d["Class"]: d for d in vm["Displays"]}
    assert all(c.startswith("rviz/") for c in displays)
    assert {"rviz/RobotModel", "rviz/TF", "rviz/MarkerArray", "rviz/PoseWithCovariance", "rviz/PoseArray"} <= set(displays)
    assert displays["rviz/RobotModel"]["Robot Description"] == ROBOT_DESCRIPTION.lstrip("/")
    assert displays["rviz/MarkerArray"]["Marker Topic"] == EST_MARKERS
    assert displays["rviz/PoseWithCovariance"]["Topic"] == EST_TIP
    assert displays["rviz/PoseArray"]["Topic"] == EST_BACKBONE
    assert all(c["Class"].startswith("rviz/") for c in vm["Tools"]) and vm["Views"]["Current"]["Class"] == "rviz/Orbit"
