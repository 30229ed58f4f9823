"""Bags: round trips in every storage, odd inputs, errors, atomic outputs."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import ROBOT
from iscr_fusion.errors import BagError
from iscr_fusion.estimation.types import Estimate
from iscr_fusion.io.bags import BagWriter, read_estimates, read_for_robot, write_estimates, write_simulation
from iscr_fusion.simulation.simulate import simulate


@pytest.fixture(scope="module")
def small_sim(iscr):
    return simulate(iscr, duration=1.0, rate=20.0, joint_rate=10.0, seed=3, dropout_rate=0.05)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_round_trip_readings_and_stamps(iscr, small_sim, tmp_path, storage):
    out = tmp_path / ("sim.bag" if storage == "ros1" else "sim")
    write_simulation(small_sim, out, storage=storage)
    rec = read_for_robot(out, iscr)
    strings = rec.strings
    joints = [m for m in rec.measurements if m.kind == "joints"]
    assert [m.t_ns for m in strings] == [t for t, _ in small_sim.strings]
    assert [m.t_ns for m in joints] == [t for t, _ in small_sim.joints]
    for m, (t, d) in zip(strings, small_sim.strings):
        assert m.readings == d  # exact float64 round trip, dropouts stay dropped
    for m, (t, d) in zip(joints, small_sim.joints):
        assert m.readings == d
    assert rec.unknown_names == {}
    assert len(rec.truth_tip) == len(strings)
    t0 = strings[0].t_ns
    assert np.allclose(rec.truth_tip[t0], small_sim.truth_tip[0], atol=1e-12)
    assert rec.truth_backbone[t0].shape == (2 * 51, 4, 4)
    assert all(a.t_ns <= b.t_ns for a, b in zip(rec.measurements, rec.measurements[1:]))


def test_time_window(iscr, small_sim, tmp_path):
    write_simulation(small_sim, tmp_path / "w")
    rec = read_for_robot(tmp_path / "w", iscr, start_s=0.25, end_s=0.5)
    t = np.array([m.t_ns for m in rec.strings]) - small_sim.strings[0][0]
    assert t.min() >= 0.25e9 - 1e6 and t.max() <= 0.5e9 and len(t) == 5


def test_extra_topics_unknown_names_and_out_of_order_stamps(iscr, tmp_path):
    out = tmp_path / "odd"
    with BagWriter(out) as w:
        T = w.T
        txt = T["std_msgs/msg/String"](data="hello")
        w.write("/chatter", txt, 5)
        stamps = [3_000_000_000, 1_000_000_000, 2_000_000_000]  # received in this order
        for k, st in enumerate(stamps):
            w.write("/iscr/strings", w.joint_state(st, ["seg1/s1", "mystery", "seg2/s2"], [0.1 * k, 9.0, 0.2 * k]),
                    10_000_000_000 + k)
        w.write("/joint_states", w.joint_state(0, ["j1", "gripper"], [0.5, 1.0]), 1_500_000_000)  # zero stamp
    rec = read_for_robot(out, iscr)
    assert [m.t_ns for m in rec.measurements] == [1_000_000_000, 1_500_000_000, 2_000_000_000, 3_000_000_000]
    assert rec.measurements[0].readings == {"seg1/s1": 0.1, "seg2/s2": 0.2}
    assert rec.measurements[1].readings == {"j1": 0.5}  # stamp 0: the bag's receive time
    assert rec.unknown_names == {"mystery": 3, "gripper": 1}


def test_bad_inputs_give_bag_errors(iscr, tmp_path, small_sim):
    with pytest.raises(BagError, match="no such bag"):
        read_for_robot(tmp_path / "missing", iscr)
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"\x00\xffnot a bag at all" * 10)
    with pytest.raises(BagError, match="cannot read bag"):
        read_for_robot(junk, iscr)
    write_simulation(small_sim, tmp_path / "t.bag", storage="ros1")
    cut = tmp_path / "cut.bag"
    cut.write_bytes((tmp_path / "t.bag").read_bytes()[:3000])
    with pytest.raises(BagError):
        read_for_robot(cut, iscr)
    with BagWriter(tmp_path / "other") as w:
        w.write("/chatter", w.T["std_msgs/msg/String"](data="x"), 1)
    with pytest.raises(BagError, match="has neither"):
        read_for_robot(tmp_path / "other", iscr)


def test_outputs_are_atomic_and_never_overwritten(tmp_path, small_sim):
    out = tmp_path / "o"
    write_simulation(small_sim, out)
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(BagError, match="exists already"):
        write_simulation(small_sim, out)
    assert sorted(p.name for p in out.iterdir()) == before
    with pytest.raises(RuntimeError):
        with BagWriter(tmp_path / "half") as w:
            w.write("/x", w.T["std_msgs/msg/String"](data="x"), 1)
            raise RuntimeError("boom")
    assert not (tmp_path / "half").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["o"]  # no partial leftovers
    write_simulation(small_sim, out, force=True)
    assert (out / "metadata.yaml").exists() and (out / "o.mcap").exists()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_estimate_bag_round_trip(tmp_path, storage, rng):
    from iscr_fusion.kinematics.lie import se3_exp
    ests = []
    for k in range(3):
        A = rng.normal(size=(6, 6))
        n = 4
        B = rng.normal(size=(n, n))
        ests.append(Estimate(1_000 + k, rng.normal(size=n), B @ B.T, se3_exp(rng.normal(size=6)), A @ A.T,
                             np.stack([se3_exp(rng.normal(size=6)) for _ in range(5)])))
    out = tmp_path / ("e.bag" if storage == "ros1" else "e")
    assert write_estimates(out, ests, "base", storage=storage) == 3
    back = read_estimates(out)
    assert back.t_ns.tolist() == [1000, 1001, 1002]
    for e, tip, cov, bb, m, P in zip(ests, back.tip, back.tip_cov, back.backbone, back.mean, back.cov):
        assert np.allclose(tip, e.tip, atol=1e-12) and np.allclose(cov, e.tip_cov)
        assert np.allclose(bb, e.backbone, atol=1e-12)
        assert np.allclose(m, e.mean) and np.allclose(P, e.cov)


def test_custom_strings_message_with_field_mapping(iscr, tmp_path, capsys):
    from rosbags.typesys import get_types_from_msg

    from iscr_fusion.cli import main
    from iscr_fusion.io.bags import CustomStrings
    msgdef = "std_msgs/Header header\nfloat64[] lengths\nuint32 n_modes\n"
    (tmp_path / "StringLengths.msg").write_text(msgdef)
    order = [n for s in iscr.segments for n in s.strings.names]
    with BagWriter(tmp_path / "c") as w:
        w.ts.register(get_types_from_msg(msgdef, "cr_msgs/msg/StringLengths"))
        for k in range(5):
            msg = w.T["cr_msgs/msg/StringLengths"](header=w.header(1_000_000_000 + k * 20_000_000, "base"),
                                                   lengths=np.arange(8) * 1e-4 + k * 1e-5, n_modes=5)
            w.write("/iscr/strings", msg, 1_000_000_000 + k * 20_000_000)
    custom = CustomStrings.from_file(tmp_path / "StringLengths.msg", "cr_msgs/msg/StringLengths", "lengths")
    rec = read_for_robot(tmp_path / "c", iscr, custom=custom)
    assert len(rec.strings) == 5
    assert list(rec.strings[2].readings) == order
    assert np.allclose(list(rec.strings[2].readings.values()), np.arange(8) * 1e-4 + 2e-5)
    args = ["track", str(tmp_path / "c"), "--robot", ROBOT, "--out",
            str(tmp_path / "e"), "--strings-msg", str(tmp_path / "StringLengths.msg"),
            "--strings-type", "cr_msgs/msg/StringLengths", "--values-field", "lengths", "--quiet"]
    assert main(args) == 0
    assert main(args[:-1] + ["--force", "--values-field", "nope"]) == 2
    assert "has no field 'nope'" in capsys.readouterr().err
