"""Vectorised message decoding and encoding (io.wire) equal the per-pose rosbags code they replace,
for ROS 1 and ROS 2 (CDR) bags; the vectorised quaternion equals the per-matrix one."""
from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from iscr_fusion.estimation.types import Estimate
from iscr_fusion.io import wire
from iscr_fusion.io.reader import read_for_robot
from iscr_fusion.io.writer import write_estimates, write_simulation
from iscr_fusion.kinematics.lie import rotation_from_quaternion, se3_exp
from iscr_fusion.simulation.simulate import simulate

FORMATS = ["ros1", "cdr"]


def store(fmt):
    return get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)


def serialize(st, fmt, msg, little_endian=True):
    if fmt == "ros1":
        return bytes(st.serialize_ros1(msg, msg.__msgtype__))
    return bytes(st.serialize_cdr(msg, msg.__msgtype__, little_endian=little_endian))


def quaternion_per_matrix(m):
    """The per-matrix quaternion the vectorised one replaces (Shepperd, one matrix at a time)."""
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def pose_msg(T, types):
    """geometry_msgs/Pose of a 4x4, pose by pose (the code the vectorised writers replace)."""
    q = quaternion_per_matrix(T[:3, :3])
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def pose_matrix(p):
    """4x4 of a deserialised Pose, pose by pose (the code the vectorised readers replace)."""
    T = np.eye(4)
    o = p.orientation
    T[:3, :3] = rotation_from_quaternion(np.array([o.x, o.y, o.z, o.w]))
    T[:3, 3] = [p.position.x, p.position.y, p.position.z]
    return T


def header(types, fmt, t_ns, frame, seq):
    stamp = types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    if fmt == "ros1":
        return types["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame)
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def frames(rng, n):
    F = np.stack([se3_exp(rng.normal(size=6) * 2.0) for _ in range(n)]) if n else np.zeros((0, 4, 4))
    if n > 3:  # rotations by ~pi about each axis: every branch of the quaternion
        for k, ax in enumerate(np.eye(3)):
            F[k] = se3_exp(np.concatenate([ax * (np.pi - 1e-3), [0.1, 0.2, 0.3]]))
    return F


def test_vectorised_quaternion_equals_the_per_matrix_one(rng):
    F = frames(rng, 200)
    Q = wire.matrices_to_poses(F)[:, 3:]
    for T, q in zip(F, Q):
        assert np.allclose(q, quaternion_per_matrix(T[:3, :3]), rtol=0, atol=1e-15)
    assert np.allclose(wire.poses_to_matrices(wire.matrices_to_poses(F)), F, rtol=0, atol=1e-14)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("n", [0, 1, 102])
def test_pose_messages_encode_and_decode_as_rosbags(fmt, n, rng):
    st = store(fmt)
    T = st.types
    ros1 = fmt == "ros1"
    F = frames(rng, n)
    for frame in ("", "b", "base", "a_frame"):  # every string padding
        t = 1_234_567_890_123
        h = header(T, fmt, t, frame, 7)
        ref = serialize(st, fmt, T["geometry_msgs/msg/PoseArray"](header=h, poses=[pose_msg(f, T) for f in F]))
        assert wire.encode_pose_array(t, frame, wire.matrices_to_poses(F), ros1, 7) == ref
        back = st.deserialize_ros1(ref, "geometry_msgs/msg/PoseArray") if ros1 else \
            st.deserialize_cdr(ref, "geometry_msgs/msg/PoseArray")
        t2, G = wire.decode_pose_array(ref, ros1)
        assert t2 == t and G.shape == (n, 4, 4)
        for g, p in zip(G, back.poses):
            assert np.array_equal(g, pose_matrix(p))
        if n:
            ref = serialize(st, fmt, T["geometry_msgs/msg/PoseStamped"](header=h, pose=pose_msg(F[0], T)))
            assert wire.encode_pose_stamped(t, frame, wire.matrices_to_poses(F[0]), ros1, 7) == ref
            assert np.array_equal(wire.decode_pose_stamped(ref, ros1)[1], pose_matrix(pose_msg(F[0], T)))
            C = rng.normal(size=(6, 6))
            msg = T["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=h, pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose_msg(F[0], T), covariance=C.ravel()))
            ref = serialize(st, fmt, msg)
            assert wire.encode_pose_with_covariance(t, frame, wire.matrices_to_poses(F[0]), C, ros1, 7) == ref
            t3, P, C3 = wire.decode_pose_with_covariance(ref, ros1)
            assert t3 == t and np.array_equal(C3, C) and np.array_equal(P, pose_matrix(pose_msg(F[0], T)))


@pytest.mark.parametrize("fmt", FORMATS)
def test_joint_state_and_float_array_encode_and_decode_as_rosbags(fmt, rng):
    st = store(fmt)
    T = st.types
    ros1 = fmt == "ros1"
    for names in ([], ["j1"], ["seg1/s1", "seg1/s2", "seg2/s10", "x"]):
        pos = rng.normal(size=len(names))
        h = header(T, fmt, 5_000_000_001, "base", 3)
        msg = T["sensor_msgs/msg/JointState"](header=h, name=names, position=pos, velocity=np.zeros(0),
                                              effort=np.zeros(0))
        ref = serialize(st, fmt, msg)
        assert wire.encode_joint_state(5_000_000_001, "base", names, pos, ros1, 3) == ref
        d = wire.decode_joint_state(ref, ros1)
        assert d.stamp_ns == 5_000_000_001 and d.names == names and np.array_equal(d.position, pos)
        if not ros1:  # big-endian CDR is read too
            d = wire.decode_joint_state(serialize(st, fmt, msg, little_endian=False), ros1)
            assert d.names == names and np.array_equal(d.position, pos)
    D = T["std_msgs/msg/MultiArrayDimension"]
    for dims in ([("state", 3)], [("state", 4), ("covariance", 16)]):
        data = rng.normal(size=sum(n for _, n in dims))
        msg = T["std_msgs/msg/Float64MultiArray"](
            layout=T["std_msgs/msg/MultiArrayLayout"](dim=[D(label=lab, size=n, stride=n) for lab, n in dims],
                                                      data_offset=0), data=data)
        ref = serialize(st, fmt, msg)
        assert wire.encode_float64_array(dims, data, ros1) == ref
        back_dims, back = wire.decode_float64_array(ref, ros1)
        assert back_dims == dims and np.array_equal(back, data)


def raw_messages(path):
    """Every message of a bag as (topic, receive time, bytes)."""
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        return [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_bags_written_and_read_vectorised_equal_the_per_pose_code(iscr, tmp_path, storage, rng):
    """write_simulation and write_estimates write the bytes the per-pose writer wrote, and reading
    gives the truth poses the per-pose reader gave."""
    from iscr_fusion.io.writer import BagWriter
    sim = simulate(iscr, duration=0.5, rate=20.0, seed=4)
    ext = ".bag" if storage == "ros1" else ""
    new, old = tmp_path / f"new{ext}", tmp_path / f"old{ext}"
    write_simulation(sim, new, storage=storage)
    with BagWriter(old, storage) as w:  # the per-pose writer, message objects pose by pose
        T = w.T
        events = sorted([(t, 0, d) for t, d in sim.strings] + [(t, 1, d) for t, d in sim.joints], key=lambda e: e[:2])
        k = 0
        for t, kind, d in events:
            rx = t + 1_000_000
            topic = iscr.topics["strings" if kind == 0 else "joints"]
            w.write(topic, w.joint_state(t, list(d), np.array(list(d.values())), iscr.base_frame, topic), rx)
            if kind == 0:  # ROS 1 header seq numbers count per topic
                w.write("/iscr/truth/tip", T["geometry_msgs/msg/PoseStamped"](
                    header=w.header(t, iscr.base_frame, "/iscr/truth/tip"), pose=pose_msg(sim.truth_tip[k], T)), rx)
                w.write("/iscr/truth/backbone", T["geometry_msgs/msg/PoseArray"](
                    header=w.header(t, iscr.base_frame, "/iscr/truth/backbone"), poses=[pose_msg(f, T) for f in sim.truth_backbone[k]]), rx)
                w.write("/iscr/truth/state", w.float_array([("state", iscr.state_size)], sim.truth_state[k]), rx)
                k += 1
    assert raw_messages(new) == raw_messages(old)
    rec = read_for_robot(new, iscr)
    with AnyReader([new], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        conns = [c for c in r.connections if c.topic == "/iscr/truth/backbone"]
        for c, _, raw in r.messages(connections=conns):
            msg = r.deserialize(raw, c.msgtype)
            t = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert np.array_equal(rec.truth_backbone[t], np.stack([pose_matrix(p) for p in msg.poses]))
    ests = [Estimate(10_000 + i, rng.normal(size=4), np.eye(4) * (i + 1), se3_exp(rng.normal(size=6)),
                     np.eye(6) * i, frames(rng, 5)) for i in range(3)]
    write_estimates(tmp_path / f"e{ext}", ests, "base", storage=storage)
    with BagWriter(tmp_path / f"e_old{ext}", storage) as w:
        T = w.T
        for e in ests:
            w.write("/iscr/estimate/tip", T["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=w.header(e.t_ns, "base", "/iscr/estimate/tip"), pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=pose_msg(e.tip, T), covariance=e.tip_cov.reshape(36))), e.t_ns)
            w.write("/iscr/estimate/backbone", T["geometry_msgs/msg/PoseArray"](
                header=w.header(e.t_ns, "base", "/iscr/estimate/backbone"), poses=[pose_msg(f, T) for f in e.backbone]),
                    e.t_ns)
            w.write("/iscr/estimate/state", w.float_array([("state", 4), ("covariance", 16)],
                                                          np.concatenate([e.mean, e.cov.ravel()])), e.t_ns)
    assert raw_messages(tmp_path / f"e{ext}") == raw_messages(tmp_path / f"e_old{ext}")


@pytest.mark.parametrize("fmt", FORMATS)
def test_layouts_encode_many_messages_as_the_one_message_encoders(fmt, rng):
    """A chunk of messages filled into one byte array (wire.Layout) equals the same messages encoded
    one at a time, for every string padding, stamp and (ROS 1) sequence number."""
    ros1 = fmt == "ros1"
    m = 7
    t = np.array([0, 1, 999_999_999, 1_000_000_000, 1_700_000_000_123_456_789, (1 << 31) * 10**9 - 1,
                  12_345_678_901], dtype=np.int64)
    seqs = rng.integers(0, 1 << 33, size=(m, 3))  # beyond 2^32: wrapped, as the one-message encoder does
    for frame in ("", "b", "base", "a_frame"):
        rows = wire.matrices_to_poses(frames(rng, m))
        cov = rng.normal(size=(m, 36))
        got = wire.pose_with_covariance_layout(frame, ros1).encode(t, np.c_[rows, cov], seqs[:, 0])
        assert got == [wire.encode_pose_with_covariance(int(t[i]), frame, rows[i], cov[i], ros1, int(seqs[i, 0]))
                       for i in range(m)]
        for n in (0, 1, 5):
            poses = rng.normal(size=(m, n, 7))
            got = wire.pose_array_layout(frame, n, ros1).encode(t, poses.reshape(m, -1), seqs[:, 1])
            assert got == [wire.encode_pose_array(int(t[i]), frame, poses[i], ros1, int(seqs[i, 1])) for i in range(m)]
        edges = [(frame, "c"), ("c", "child_2"), ("child_2", frame + "x")]
        poses = rng.normal(size=(m, 3, 7))
        got = wire.tf_layout(edges, ros1).encode(t, poses.reshape(m, -1), seqs)
        assert got == [wire.encode_tf_message(int(t[i]), edges, poses[i], ros1, seqs[i].tolist()) for i in range(m)]
    for dims, k in (([("state", 3)], 3), ([("state", 4), ("covariance", 16)], 20), ([], 0)):
        data = rng.normal(size=(m, k))
        got = wire.float64_array_layout(dims, k, ros1).encode(t, data)
        assert got == [wire.encode_float64_array(dims, data[i], ros1) for i in range(m)]
    with pytest.raises(wire.WireError, match="stamp"):
        wire.pose_array_layout("b", 1, ros1).encode(np.array([(1 << 32) * 10**9]), np.zeros((1, 7)),
                                                np.zeros(1, dtype=np.int64))


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_writers_types_are_defined_as_in_rosbags_stores(fmt):
    """The bag writer's type store (only the types it writes) defines each of them as rosbags' ROS 2
    Humble / ROS 1 Noetic store does: the same fields, so the same message definitions and hashes in
    the bags' connections."""
    from rosbags.typesys import get_types_from_msg

    from iscr_fusion.io.messages import DEFINITIONS, typestore
    from iscr_fusion.io.tf import TF_MESSAGE
    ros1 = fmt == "ros1"
    ours, ref = typestore(ros1), store(fmt)
    if TF_MESSAGE not in ref.fielddefs:  # rosbags' ROS 1 store lacks it: written from its definition
        ref.register(get_types_from_msg(DEFINITIONS[TF_MESSAGE], TF_MESSAGE))
    assert set(ours.fielddefs) == set(DEFINITIONS) | {"builtin_interfaces/msg/Duration"}
    for name in DEFINITIONS:
        assert ours.fielddefs[name] == ref.fielddefs[name], name
        assert ours.generate_msgdef(name, ros_version=1 if ros1 else 2) == \
            ref.generate_msgdef(name, ros_version=1 if ros1 else 2)
        if not ros1:
            assert ours.hash_rihs01(name) == ref.hash_rihs01(name)


@pytest.mark.parametrize("fmt", FORMATS)
def test_joint_states_repeating_or_changing_their_names_decode_as_rosbags(fmt, rng):
    """The decoder skips names it saw in the previous message of the same shape: messages that
    repeat, change (same count, other names or lengths) or shift (another frame id: another
    alignment) their names all decode as rosbags decodes them."""
    st = store(fmt)
    T = st.types
    lists = [["a", "bb"], ["a", "bc"], ["ab", "c"], ["seg1/s1", "x"], ["a", "bb"]]
    msgs = []
    for k in range(40):
        names = lists[k % len(lists)] if k % 7 else lists[(k // 7) % len(lists)]
        h = header(T, fmt, 10**9 + k, "b" * (k % 5), k)
        msgs.append(serialize(st, fmt, T["sensor_msgs/msg/JointState"](header=h, name=names,
                              position=rng.normal(size=2), velocity=np.zeros(0), effort=np.zeros(0))))
    for raw in msgs + msgs[::-1]:
        ref = st.deserialize_ros1(raw, "sensor_msgs/msg/JointState") if fmt == "ros1" else \
            st.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
        d = wire.decode_joint_state(raw, fmt == "ros1")
        assert d.names == ref.name and np.array_equal(d.position, ref.position) and d.frame_id == ref.header.frame_id
