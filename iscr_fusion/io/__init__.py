"""Input and output: ROS 1 / ROS 2 bags (:mod:`~iscr_fusion.io.bags`) and live UDP sensor packets
(:mod:`~iscr_fusion.io.udp`).  Messages become :class:`~iscr_fusion.estimation.types.Measurement` s
for the estimators, and estimates go back out as bags."""
