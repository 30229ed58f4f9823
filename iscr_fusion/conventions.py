"""Names and defaults that every part of iscr-fusion shares (``datasets/README.md``).

Topic names of the bags in and out (sections 3 and 4), the default sensor topics of a robot
description (section 2), and the defaults of the estimators and of their outputs.  Each value
is defined here once; the modules and the command line import it.
"""

from __future__ import annotations

DEFAULT_TOPICS = {"strings": "/iscr/strings", "joints": "/joint_states"}
"""Sensor topics of a description that names none (section 2)."""

TRUTH_TIP = "/iscr/truth/tip"
"""Simulated bags: truth tip pose, ``geometry_msgs/msg/PoseStamped`` (section 3)."""
TRUTH_BACKBONE = "/iscr/truth/backbone"
"""Simulated bags: truth backbone frames, ``geometry_msgs/msg/PoseArray`` (section 3)."""
TRUTH_STATE = "/iscr/truth/state"
"""Modal-truth bags: the true robot state, ``std_msgs/msg/Float64MultiArray``."""

SIMULATED_LATENCY_NS = 1_000_000
"""Receive time = stamp + 1 ms in simulated bags."""

EST_TIP = "/iscr/estimate/tip"
"""Estimate bags: tip pose with covariance, ``geometry_msgs/msg/PoseWithCovarianceStamped``."""
EST_BACKBONE = "/iscr/estimate/backbone"
"""Estimate bags: backbone frames, ``geometry_msgs/msg/PoseArray``."""
EST_STATE = "/iscr/estimate/state"
"""Estimate bags: state mean then covariance, ``std_msgs/msg/Float64MultiArray``."""
EST_MARKERS = "/iscr/estimate/markers"
"""RViz markers (backbone, covariance ellipsoids, string paths), ``visualization_msgs/msg/MarkerArray``:
published by the live node, and in estimate bags at most :data:`BAG_MARKER_RATE` per second."""
BAG_MARKER_RATE = 10.0
"""Most marker arrays per second of stamp time [Hz] in an estimate bag (a bag's size then grows with
its duration, not with its message rate; RViz and Foxglove interpolate nothing, 10 Hz looks smooth)."""
EST_SMOOTHED_TIP = "/iscr/estimate/smoothed/tip"
"""``--lag S``: the fixed-lag smoother's tip (as :data:`EST_TIP`), stamped with its measurement time."""
EST_SMOOTHED_BACKBONE = "/iscr/estimate/smoothed/backbone"
"""``--lag S``: the fixed-lag smoother's backbone (as :data:`EST_BACKBONE`)."""
EST_SMOOTHED_STATE = "/iscr/estimate/smoothed/state"
"""``--lag S``: the fixed-lag smoother's state and marginal covariance (as :data:`EST_STATE`)."""
SMOOTHED_TOPICS = {EST_TIP: EST_SMOOTHED_TIP, EST_BACKBONE: EST_SMOOTHED_BACKBONE, EST_STATE: EST_SMOOTHED_STATE}
"""Each estimate topic and its smoothed stream's topic."""

DEFAULT_GATE = 0.9999
"""Chi-square probability of the EKF's per-group innovation gate."""

POINTS_PER_SEGMENT = 21
"""Backbone frames per segment in estimate outputs."""

TRUTH_FRAMES_PER_SEGMENT = 51
"""Truth backbone frames per segment in simulated bags."""

SMOOTHER_MAX_ITERATIONS = 30
"""Gauss–Newton iterations of the smoother."""

MOTIONS = ("random_walk", "constant_velocity")
"""Process models of the estimators."""

STORAGES = ("mcap", "sqlite3", "ros1")
"""Bag storages that can be written."""

DISKS_PER_SEGMENT = POINTS_PER_SEGMENT
"""Disk links per segment in the URDF and the TF frames (``/tf`` live and in estimate bags), evenly
spaced in arc length from the segment's base to its end, like the backbone frames of the estimates."""

ROBOT_DESCRIPTION = "/robot_description"
"""The URDF as ``std_msgs/msg/String`` (transient-local / latched), live and in estimate bags."""
TF = "/tf"
"""Frame transforms, ``tf2_msgs/msg/TFMessage``: base -> joint links -> disk frames -> tip."""

EXPORT_FORMATS = ("tum", "csv")
"""What ``iscr-fusion export --format`` writes (:mod:`iscr_fusion.io.export`)."""

MAX_PATHS = 64
"""Strings, and tendons, per segment (descriptions, and ``design --strings``)."""

TUNE_PARAMS = ("process", "sensors", "bias", "motion")
"""What ``iscr-fusion tune --params`` (and ``--tune-params``) may tune."""
TUNE_METHODS = ("scoring", "lbfgs", "em")
"""How ``tune`` maximises the likelihood: Fisher scoring (default), L-BFGS-B, or EM with the smoother."""

REORDER_S = 0.02
"""The ROS node's default longest hold of a message in its stamp-order buffer [s]."""
OUTPUT_DEPTH = 100
"""Default keep-last depth of the ROS node's output topics."""
MARKER_RATE = 30.0
"""Default cap of the ROS node's marker arrays per second [Hz]: RViz draws at 30 frames per second."""

DEFAULT_PROPAGATION = "linear"
"""How the estimators' outputs carry a state covariance to the tip and the backbone
(``--propagation``).  Measured (``benchmarks/bench_tune.py``, ``tests/estimation/test_tune.py``):
on Cosserat-truth recordings the unscented transform lowers the tip NEES by 1-15% (it keeps the
second-order shortening the linearisation drops) at a higher cost of the outputs (``2 n`` sigma
points per state through the kinematics against one evaluation with its Jacobian;
``benchmarks/bench_tune.py`` times both side by side); the default stays first order,
``--propagation unscented`` is the honest choice offline."""
