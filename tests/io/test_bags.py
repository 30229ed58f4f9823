"""Bags: round trips in every storage, odd inputs, errors (only the readers' own), atomic outputs."""
from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import ROBOT
from iscr_fusion.errors import BagError
from iscr_fusion.estimation.types import Estimate
from iscr_fusion.io import reader, wire
from iscr_fusion.io.reader import BagQuery, read_estimates, read_for_robot, read_recording
from iscr_fusion.io.stream import MeasurementStream, stream_for_robot
from iscr_fusion.io.writer import BagWriter, write_estimates, write_simulation
from iscr_fusion.simulation.simulate import simulate

CLI = str(Path(sys.executable).with_name("iscr-fusion"))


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
    from iscr_fusion.io.reader import CustomStrings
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


def test_the_old_module_still_exports_the_bag_api():
    """``iscr_fusion.io.bags`` re-exports the names of the modules it was split into."""
    from iscr_fusion.io import bags, messages, stream, writer
    assert bags.read_for_robot is reader.read_for_robot and bags.BagQuery is reader.BagQuery
    assert bags.MeasurementStream is stream.MeasurementStream and bags.BagWriter is writer.BagWriter
    assert bags.write_estimates is writer.write_estimates and bags.MessageBuilder is messages.MessageBuilder


def test_the_query_reads_what_it_names(iscr, small_sim, tmp_path):
    write_simulation(small_sim, tmp_path / "q")
    truth = read_recording(tmp_path / "q", BagQuery.truth_only())
    assert not truth.measurements and len(truth.truth_tip) == len(small_sim.strings)
    none = read_recording(tmp_path / "q", BagQuery.for_robot(iscr, truth=False))
    assert not none.truth_tip and len(none.strings) == len(small_sim.strings)
    absolute = BagQuery.for_robot(iscr)
    t0 = small_sim.strings[0][0]
    window = read_recording(tmp_path / "q", BagQuery(absolute.sensor_names, start_ns=t0 + 250_000_000,
                                                     end_ns=t0 + 500_000_000, relative_window=False))
    assert [m.t_ns for m in window.strings] == [t for t, _ in small_sim.strings if t0 + 2.5e8 <= t <= t0 + 5e8]
    assert window.strings[0].readings == dict(small_sim.strings[5][1]) and not window.unknown_names
    nameless = read_recording(tmp_path / "q", BagQuery())  # knows no reading name: every reading is unknown
    assert not any(m.readings for m in nameless.measurements)
    assert sum(nameless.unknown_names.values()) == sum(len(d) for _, d in small_sim.strings + small_sim.joints)


def damaged_copies(small_sim, tmp_path) -> list[Path]:
    """A truncated mcap folder, a ROS 1 bag cut short and a file of random bytes named .bag."""
    write_simulation(small_sim, tmp_path / "cut")
    data = tmp_path / "cut" / "cut.mcap"
    data.write_bytes(data.read_bytes()[:-1000])
    write_simulation(small_sim, tmp_path / "whole.bag", storage="ros1")
    (tmp_path / "short.bag").write_bytes((tmp_path / "whole.bag").read_bytes()[:3000])
    (tmp_path / "whole.bag").unlink()
    (tmp_path / "junk.bag").write_bytes(np.random.default_rng(5).bytes(4096))
    return [tmp_path / "cut", tmp_path / "short.bag", tmp_path / "junk.bag"]


def test_a_damaged_bag_is_one_line_and_exit_2_through_the_cli(small_sim, tmp_path):
    for bag in damaged_copies(small_sim, tmp_path):
        p = subprocess.run([CLI, "track", str(bag), "--robot", ROBOT, "--out", str(tmp_path / "est"), "--quiet"],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 2, p.stderr
        assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr, p.stderr
        assert f"{bag}: cannot read bag (" in p.stderr, p.stderr
        assert not (tmp_path / "est").exists()


@pytest.mark.parametrize("error", [KeyError("seg1/s1"), ValueError("bad value"), IndexError("index 3"),
                                   AssertionError("invariant")])
def test_a_programming_error_in_the_read_loop_is_not_reported_as_a_damaged_bag(iscr, small_sim, tmp_path,
                                                                               monkeypatch, error):
    """An exception the readers do not raise (here from the decoder of this package, inside the read
    loop) propagates as it is, held, streamed and through the CLI: never "cannot read bag"."""
    write_simulation(small_sim, tmp_path / "rec")
    calls = []

    def broken(raw, ros1):
        calls.append(1)
        if len(calls) == 3:
            raise error
        return decode(raw, ros1)

    decode = wire.decode_joint_state
    monkeypatch.setattr(wire, "decode_joint_state", broken)
    with pytest.raises(type(error)) as held:
        read_for_robot(tmp_path / "rec", iscr)
    assert held.value is error
    calls.clear()
    with pytest.raises(type(error)), stream_for_robot(tmp_path / "rec", iscr) as s:
        list(s)
    calls.clear()
    from iscr_fusion.cli import main
    with pytest.raises(type(error)):
        main(["track", str(tmp_path / "rec"), "--robot", ROBOT, "--out", str(tmp_path / "est"), "--quiet"])
    assert not (tmp_path / "est").exists()


def test_only_the_readers_own_errors_become_bag_errors(iscr, small_sim, tmp_path, monkeypatch, rng):
    """rosbags' message iterator: its ReaderError is a damaged bag (one line); a KeyError raised
    there is not one of the readers' errors and propagates (recordings and estimate bags)."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import ReaderError

    from iscr_fusion.kinematics.lie import se3_exp
    write_simulation(small_sim, tmp_path / "rec")
    ests = [Estimate(1_000 + k, np.zeros(4), np.eye(4), se3_exp(rng.normal(size=6)), np.eye(6), np.zeros((0, 4, 4)))
            for k in range(8)]
    write_estimates(tmp_path / "est", ests, "base")
    messages = AnyReader.messages
    raised: list[BaseException] = []

    def failing(self, *a, **k):
        for i, item in enumerate(messages(self, *a, **k)):
            if i == 4:
                raise raised[0]
            yield item

    monkeypatch.setattr(AnyReader, "messages", failing)
    raised.append(ReaderError("chunk 3 is damaged"))
    with pytest.raises(BagError, match=r"rec: cannot read bag \(ReaderError: chunk 3 is damaged\)"):
        read_for_robot(tmp_path / "rec", iscr)
    with pytest.raises(BagError, match="chunk 3 is damaged"), MeasurementStream(
            tmp_path / "rec", BagQuery.for_robot(iscr)) as s:
        list(s)
    with pytest.raises(BagError, match=r"est: cannot read bag \(ReaderError: chunk 3 is damaged\)"):
        read_estimates(tmp_path / "est")
    raised[0] = KeyError("not a reader error")
    for read in (lambda: read_for_robot(tmp_path / "rec", iscr), lambda: read_estimates(tmp_path / "est")):
        with pytest.raises(KeyError, match="not a reader error"):
            read()


def test_a_bag_without_message_definitions_is_read_with_rosbags_ros2_types(iscr, small_sim, tmp_path):
    """A rosbag2 sqlite3 bag of ROS 2 before Iron embeds no message definitions: it is read with
    rosbags' ROS 2 Humble types (every other bag with the definitions it carries)."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    write_simulation(small_sim, tmp_path / "old", storage="sqlite3")
    before = read_for_robot(tmp_path / "old", iscr)
    with sqlite3.connect(tmp_path / "old" / "old.db3") as c:
        c.execute("delete from message_definitions")
    with pytest.raises(AnyReaderError, match=reader.NO_DEFINITIONS), AnyReader([tmp_path / "old"]):
        pass
    after = read_for_robot(tmp_path / "old", iscr)
    assert [(m.t_ns, m.kind, m.readings) for m in after.measurements] == \
        [(m.t_ns, m.kind, m.readings) for m in before.measurements]
    assert after.truth_tip.keys() == before.truth_tip.keys()


def test_an_exception_rosbags_raises_inside_its_parser_is_a_damaged_bag(iscr, small_sim, tmp_path):
    """Not every failure of rosbags on damaged bytes is one of its declared errors: its ROS 1 reader
    asserts that a message record's time equals its index entry.  Raised inside rosbags, that is
    the reader's error: one line."""
    write_simulation(small_sim, tmp_path / "t.bag", storage="ros1")
    data = bytearray((tmp_path / "t.bag").read_bytes())
    at = data.index(b"time=", data.index(b"op=\x02")) + len("time=") + 5  # the first message record's nanoseconds
    data[at] ^= 0x01
    (tmp_path / "bad.bag").write_bytes(bytes(data))
    with pytest.raises(BagError, match=r"bad.bag: cannot read bag \(AssertionError"):
        read_for_robot(tmp_path / "bad.bag", iscr)
    assert reader.raised_by_reader(AssertionError()) is False  # the same type raised here: not the reader's
