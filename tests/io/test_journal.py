"""The live session's journal: write errors reported at once, recovery that resynchronises after
damage, and counts recovered equal to the live ones."""
from __future__ import annotations

import errno
import os
import struct
import threading

import numpy as np
import pytest

from iscr_fusion.estimation.online import OnlineSession
from iscr_fusion.estimation.replay import run_tracker
from iscr_fusion.io import journal as jmod
from iscr_fusion.io.bags import read_for_robot, write_simulation
from iscr_fusion.io.journal import MAGIC_V1, JournalWriter, encode_record, read_journal
from iscr_fusion.io.udp import LiveReceiver, encode_packet, packet_names, recording_packets, send_packets
from iscr_fusion.simulation.simulate import simulate

SENDER = ("127.0.0.1", 4242)


@pytest.fixture(scope="module")
def rec(tmp_path_factory, iscr_module):
    d = tmp_path_factory.mktemp("journal")
    write_simulation(simulate(iscr_module, duration=2.0, rate=50.0, seed=3), d / "b")
    return read_for_robot(d / "b", iscr_module)


@pytest.fixture(scope="module")
def iscr_module():
    from helpers import ROBOT
    from iscr_fusion.kinematics.robot import Robot
    return Robot.from_yaml(ROBOT)


def _journal(path, packets):
    j = JournalWriter(path)
    for k, p in enumerate(packets):
        j.append(p, SENDER, k * 1_000_000, 0)
    j.close(keep=True)
    return path.read_bytes()


class _FullDisk:
    """``os`` for the journal module, whose ``write`` fails (ENOSPC, or a short write) after ``n`` calls."""

    def __init__(self, n, short=False):
        self.n, self.short = n, short

    def __getattr__(self, name):
        return getattr(os, name)

    def write(self, fd, data):
        if self.n <= 0:
            if self.short:
                return os.write(fd, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.n -= 1
        return os.write(fd, data)


@pytest.mark.parametrize("short", [False, True])
def test_a_full_disk_is_reported_at_once(tmp_path, monkeypatch, short):
    lines = []
    monkeypatch.setattr(jmod, "os", _FullDisk(1 + 10, short))  # the magic, then 10 records fit
    j = JournalWriter(tmp_path / "s.journal", on_error=lines.append)
    for k in range(10):
        j.append(b"x" * 50, SENDER, k, 0)
    assert lines == [] and not j.failed
    j.append(b"y" * 50, SENDER, 10, 0)  # the disk is full now: reported by this very call
    assert len(lines) == 1 and "No space left on device" in lines[0] and "after 10 records" in lines[0]
    assert "goes on without a journal" in lines[0] and j.failed and j.records == 10
    for k in range(5):
        j.append(b"z" * 50, SENDER, 11 + k, 0)
    assert len(lines) == 1 and j.records == 10  # once
    assert "FAILED after 10 records" in j.summary()
    j.close(keep=True)
    faults = read_journal(tmp_path / "s.journal", _robot()).faults
    assert faults["packets"] == 10  # the 10 records written read back
    assert faults.get("journal_cut", 0) == (1 if short else 0)


def _robot():
    from helpers import ROBOT
    from iscr_fusion.kinematics.robot import Robot
    return Robot.from_yaml(ROBOT)


def _record_offsets(data):
    offs, i = [], len(jmod.MAGIC)
    while i < len(data):
        offs.append(i)
        (n,) = struct.unpack_from("<I", data, i + 4)
        i += jmod._RECORD.size + n + 4
    return offs


@pytest.mark.parametrize("damage", ["length", "crc", "marker", "span", "zeros"])
def test_a_journal_damaged_in_the_middle_recovers_every_intact_record(rec, iscr_module, tmp_path, damage):
    packets = recording_packets(iscr_module, rec.measurements)
    good = read_journal(tmp_path / "g.journal", iscr_module) if _journal(tmp_path / "g.journal", packets) else None
    data = bytearray((tmp_path / "g.journal").read_bytes())
    offs = _record_offsets(bytes(data))
    k = len(offs) // 2
    lost = [k]
    if damage == "length":  # one corrupted length field (the case)
        struct.pack_into("<I", data, offs[k] + 4, 0x7FFF0000)
    elif damage == "crc":
        data[offs[k] + 40] ^= 0x10
    elif damage == "marker":
        data[offs[k]] ^= 0xFF
    elif damage == "span":  # garbage over three records, cutting into a fourth
        lost = [k, k + 1, k + 2, k + 3]
        noise = np.random.default_rng(1).integers(0, 256, offs[k + 3] + 7 - offs[k], dtype=np.uint8)
        data[offs[k] + 3:offs[k + 3] + 10] = noise.tobytes()
    else:  # a block of zeros where two records were
        lost = [k, k + 1]
        data[offs[k]:offs[k + 2]] = bytes(offs[k + 2] - offs[k])
    (tmp_path / "d.journal").write_bytes(bytes(data))
    got = read_journal(tmp_path / "d.journal", iscr_module)
    expected = [m for i, m in enumerate(good.measurements) if i not in lost]
    assert [m.t_ns for m in got.measurements] == [m.t_ns for m in expected]
    assert got.faults["journal_damaged"] == 1 and "journal_cut" not in got.faults
    skipped = got.faults["journal_skipped_bytes"]
    assert skipped == offs[lost[-1] + 1] - offs[k]  # from the damage to the next intact record
    if damage in ("length", "crc", "marker"):
        assert got.faults["journal_skipped_records"] == 1 and skipped == offs[k + 1] - offs[k]
    elif damage == "zeros":
        assert got.faults["journal_skipped_records"] == 1  # the zeros hold no record marker
    # the estimates after the damage are the offline EKF's on the intact records
    assert run_tracker(iscr_module, got.measurements).t_ns[-1] == run_tracker(iscr_module, expected).t_ns[-1]


def test_a_record_cut_by_a_crash_ends_the_journal(rec, iscr_module, tmp_path):
    data = _journal(tmp_path / "g.journal", recording_packets(iscr_module, rec.measurements[:20]))
    (tmp_path / "c.journal").write_bytes(data[:-7])
    got = read_journal(tmp_path / "c.journal", iscr_module)
    assert len(got.measurements) == 19 and got.faults["journal_cut"] == 1 and "journal_damaged" not in got.faults


def test_a_format_1_journal_is_still_read(rec, iscr_module, tmp_path):
    packets = recording_packets(iscr_module, rec.measurements)
    body = b"".join(struct.pack("<I", len(p)) + p for p in packets)
    (tmp_path / "old.journal").write_bytes(MAGIC_V1 + body)
    got = read_journal(tmp_path / "old.journal", iscr_module)
    assert [m.t_ns for m in got.measurements] == [m.t_ns for m in rec.measurements]


def test_live_and_recovered_counts_are_equal(rec, iscr_module, tmp_path):
    """Forged, replayed, empty, implausibly stamped and foreign packets: the journal's replay gives
    the live session's measurements and every one of its counts, by sender too."""
    names = packet_names(iscr_module)
    packets = recording_packets(iscr_module, rec.measurements)
    far = encode_packet(1, len(packets), (2**31 - 1) * 10**9, [0.0] * len(names[1]))
    stream = [b""] + packets[:40] + [packets[12], far, b"junk"] + \
        recording_packets(iscr_module, rec.measurements[40:], first_seq=len(packets) + 1) + [b""] * 3
    journal = JournalWriter(tmp_path / "live.journal")
    rx = LiveReceiver(iscr_module, "127.0.0.1", 0, journal=journal.append)
    box = {}
    th = threading.Thread(target=lambda: box.setdefault("res", rx.run(OnlineSession(iscr_module),
                                                                      max_packets=len(stream), idle_timeout=5.0)))
    th.start()
    send_packets(stream, "127.0.0.1", rx.port)
    th.join(30)
    journal.close(keep=True)
    live = rx.recording.faults
    got = read_journal(tmp_path / "live.journal", iscr_module)
    assert live["packets"] == len(stream) and live["malformed"] == 5 and live["replayed"] == 1
    assert live["implausible_stamp"] == 1
    assert {k: v for k, v in got.faults.items() if k != "older"} == \
        {k: v for k, v in live.items() if k != "backlog_overflow"}
    assert [m.t_ns for m in got.measurements] == [m.t_ns for m in rx.recording.measurements]
    recovered = run_tracker(iscr_module, got.measurements)
    assert recovered.t_ns == box["res"].t_ns
    assert np.allclose(np.array(recovered.means), np.array(box["res"].means), atol=1e-12, rtol=0)


def test_only_accepted_datagrams_are_kept_in_the_journal():
    assert len(encode_record(b"x" * 100, SENDER, 0, 1)) == jmod._RECORD.size + 4
    assert len(encode_record(b"x" * 100, ("::1", 7), 0, 0)) == jmod._RECORD.size + 104


def _fuzz_journal(tmp_path_factory):
    """A journal of 60 records and the offsets of its records."""
    robot = _robot()
    d = tmp_path_factory.mktemp("fuzz_journal")
    write_simulation(simulate(robot, duration=0.6, rate=50.0, seed=4), d / "b")
    packets = recording_packets(robot, read_for_robot(d / "b", robot).measurements)
    data = _journal(d / "g.journal", packets)
    return robot, d, data, _record_offsets(data)


def test_fuzzed_damage_recovers_every_untouched_record(tmp_path_factory):
    """Random edits (bytes flipped, cut, inserted, zeroed, a length rewritten): the journal reads
    with no traceback, and every record none of whose bytes was touched comes back."""
    from hypothesis import strategies as st

    from fuzzing import FAST, fuzz_each
    robot, d, data, offs = _fuzz_journal(tmp_path_factory)
    ends = offs[1:] + [len(data)]
    good = [r for r in jmod.journal_records(d / "g.journal", {})]

    @st.composite
    def edits(draw):
        out = []
        for _ in range(draw(st.integers(1, 4))):
            where = draw(st.integers(len(jmod.MAGIC), len(data) - 1))
            how = draw(st.sampled_from(["flip", "zeros", "length", "insert", "delete"]))
            size = draw(st.integers(1, 300))
            out.append((how, where, size, draw(st.integers(0, 2**32 - 1))))
        return sorted(out, key=lambda e: -e[1])  # from the end: earlier offsets stay valid

    def exercise(ops):
        buf = bytearray(data)
        touched = set()
        for how, where, size, value in ops:
            if how == "flip":
                buf[where] ^= 1 << (value % 8)
                touched.add(where)
            elif how == "zeros":
                buf[where:where + size] = bytes(len(buf[where:where + size]))
                touched.update(range(where, where + size))
            elif how == "length":
                k = max(i for i, o in enumerate(offs) if o <= where)
                struct.pack_into("<I", buf, offs[k] + 4, value)
                touched.update(range(offs[k] + 4, offs[k] + 8))
            elif how == "insert":  # the records after it shift, intact: they must come back
                buf[where:where] = bytes([value % 256]) * size
                touched.update(range(where - 1, where + 1))
            else:  # (in the original offsets, widened by what the edits after it may have shifted)
                del buf[where:where + size]
                touched.update(range(where, where + size + 1200))
        path = d / "fuzzed.journal"
        path.write_bytes(bytes(buf))
        faults = {}
        got = list(jmod.journal_records(path, faults))
        intact = [good[k] for k in range(len(offs)) if not touched & set(range(offs[k], ends[k]))]
        assert all(r in got for r in intact), (ops, faults)
        read_journal(path, robot)  # and through the decoder: no traceback

    fuzz_each(FAST, "damaged journals", edits(), exercise)
