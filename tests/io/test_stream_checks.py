"""The streamed reader applies the checks of the held one: the stamp policy (same messages, same
counts) and the message types of the sensor topics (the same one line)."""
from __future__ import annotations

import numpy as np
import pytest

from iscr_fusion.errors import BagError
from iscr_fusion.io import wire
from iscr_fusion.io.checks import MAX_STAMP_NS
from iscr_fusion.io.reader import read_for_robot
from iscr_fusion.io.stream import stream_for_robot
from iscr_fusion.io.writer import BagWriter


def _write(iscr, path, stamps, storage="mcap", joints_type=wire.JOINT_STATE):
    names = list(iscr.string_names)
    jt = iscr.topics["joints"]
    with BagWriter(path, storage) as w:
        for i, (kind, t) in enumerate(stamps):
            topic = iscr.topics["strings"] if kind == "strings" else jt
            data = wire.encode_joint_state(t, "base", names, np.full(len(names), 0.1 + 1e-4 * i), w.ros1,
                                           w.next_seq())
            w.write_raw(topic, wire.JOINT_STATE, data, 1_000 + i)
        if joints_type != wire.JOINT_STATE:
            w.write_raw(jt, joints_type, wire.encode_pose_stamped(5, "base", np.r_[0, 0, 0, 0, 0, 0, 1.0], w.ros1,
                                                                  w.next_seq()), 2_000)


@pytest.mark.parametrize("storage", ["mcap", "ros1"])
def test_the_stream_applies_the_stamp_policy_of_the_held_reader(iscr, tmp_path, storage):
    s = 1_000_000_000
    bad = MAX_STAMP_NS + s if storage == "ros1" else -s  # outside [0, 2^31 s): a ROS 1 stamp is unsigned
    stamps = [("strings", 5 * s), ("strings", 6 * s), ("strings", 6 * s),  # a repeat
              ("strings", 4 * s),  # backwards: replayed in stamp order
              ("joints", 6 * s),  # the same stamp on another topic is no repeat
              ("strings", bad),  # cannot be written back: dropped
              ("strings", 8 * s), ("strings", 7 * s), ("strings", 7 * s),  # backwards and then repeated
              ("strings", 9 * s)]
    bag = tmp_path / ("rec.bag" if storage == "ros1" else "rec")
    _write(iscr, bag, stamps, storage)
    held = read_for_robot(bag, iscr)
    assert held.faults == {"bad_stamp": 1, "repeated_stamp": 2, "backwards": 2}
    with stream_for_robot(bag, iscr) as stream:
        streamed = list(stream)
    assert [(m.kind, m.t_ns, m.readings) for m in streamed] == \
        [(m.kind, m.t_ns, m.readings) for m in held.measurements]
    assert stream.faults == held.faults and stream.n_messages == len(held.measurements)


def test_the_stream_checks_the_message_types(iscr, tmp_path):
    _write(iscr, tmp_path / "rec", [("strings", 5)], joints_type=wire.POSE_STAMPED)
    with pytest.raises(BagError) as held:
        read_for_robot(tmp_path / "rec", iscr)
    with pytest.raises(BagError) as streamed:
        with stream_for_robot(tmp_path / "rec", iscr):
            pass
    assert str(held.value) == str(streamed.value)
    assert f"topic {iscr.topics['joints']} carries geometry_msgs/msg/PoseStamped, expected " \
           f"{wire.JOINT_STATE}" in str(streamed.value)
