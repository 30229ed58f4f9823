"""ROS 2 for iscr-fusion (``datasets/README.md`` section 8): the live node and ros-play.

* :mod:`~iscr_fusion.ros.node`: :class:`~iscr_fusion.ros.node.EstimatorNode` and
  :func:`~iscr_fusion.ros.node.run_node` (``iscr-fusion ros``), with the settings of
  :mod:`~iscr_fusion.ros.config` (flags and ROS parameters);
* :mod:`~iscr_fusion.ros.play`: :func:`~iscr_fusion.ros.play.play` (``iscr-fusion ros-play``);
* :mod:`~iscr_fusion.ros.reorder`: the stamp-order merge of the sensor topics (pure Python);
* :mod:`~iscr_fusion.ros.messages`, :mod:`~iscr_fusion.ros.markers`, :mod:`~iscr_fusion.ros.diagnostics`:
  what the node publishes;
* :mod:`~iscr_fusion.ros.runtime`: rclpy on demand (one error line without it), QoS profiles.

rclpy and the message packages come from the ``iscr-fusion[ros]`` extra or a sourced ROS 2; this
package imports them only when a node starts.  It never imports ``io`` or ``viz``: the commands
read bags and pass :class:`~iscr_fusion.estimation.types.Measurement` s and a rerun callback in.
"""
