"""Live sessions survive: a 1e300 packet, bad stamps, a double Ctrl-C and a late output error each
leave a complete output of what was received; a 10,000 packets/s flood reports its losses; a
session without a valid packet writes a bag that reads back; a full disk under the journal is
reported at once; a forged sender cannot feed a session with --key.  Every run is the real CLI under
the 2 GB address-space limit; the tests synchronise on the lines it prints."""
from __future__ import annotations

import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import ROBOT, wait_for_line
from iscr_fusion.cli import main
from iscr_fusion.io.bags import read_estimates, read_for_robot
from iscr_fusion.io.udp import encode_packet, packet_names, recording_packets, send_at_rate, send_packets
from iscr_fusion.kinematics.robot import Robot
from reliability import EXE, TIME_LIMIT_S, leftovers, limits, tracebacks


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    d = tmp_path_factory.mktemp("live")
    assert main(["simulate", "--robot", ROBOT, "--out", str(d / "rec"), "--duration", "10", "--rate", "10",
                 "--quiet"]) == 0
    robot = Robot.from_yaml(ROBOT)
    rec = read_for_robot(d / "rec", robot)
    return robot, rec, recording_packets(robot, rec.measurements)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, int]:
    port = free_port()
    p = subprocess.Popen([EXE, "track", "--udp", f"127.0.0.1:{port}", "--robot", ROBOT, *extra],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=limits())
    wait_for_line(p.stderr, "listening on")
    return p, port


def finish(p: subprocess.Popen) -> tuple[str, str]:
    out, err = p.communicate(timeout=TIME_LIMIT_S)
    assert tracebacks(err) == 0, err
    return out, err


def replay_estimates(tmp_path: Path, source: Path, name: str):
    """The estimates of the same packets replayed offline (a journal or a bag)."""
    assert main(["track", str(source), "--robot", ROBOT, "--out", str(tmp_path / name), "--quiet"]) == 0
    return read_estimates(tmp_path / name)


def test_a_1e300_packet_and_bad_stamps_leave_a_complete_session(session, tmp_path):
    robot, rec, packets = session
    names = packet_names(robot)
    t = rec.strings[29].t_ns + 1  # after the packets before it, before those after it
    poison = [encode_packet(1, 60, t, [1e300] * len(names[1])),  # CRC-valid, readings beyond any bound
              encode_packet(1, 61, -5_000_000_000, [0.0] * len(names[1])),  # negative stamp
              encode_packet(2, 62, 2**63 - 1, [0.0] * len(names[2]))]  # int64-extreme stamp
    stream = [encode_packet_seq(*_fields(p), seq) for seq, p in enumerate(packets[:60])]
    stream += poison + [encode_packet_seq(*_fields(p), seq) for seq, p in enumerate(packets[60:], start=63)]
    p, port = start(tmp_path, "--out", "live", "--rrd", "live.rrd", "--max-packets", str(len(stream)))
    send_packets(stream, "127.0.0.1", port)
    out, err = finish(p)
    assert p.returncode == 0, err
    assert f"{len(names[1])} readings beyond their geometric bound (dropped)" in out
    assert "2 messages stamped outside [0, 2^31 s) (dropped)" in out
    est = read_estimates(tmp_path / "live")
    strings = sum(1 for q in packets if q[5] == 1)
    assert len(est.t_ns) == strings + 1  # every strings packet, the poisoned one included (a prediction)
    assert np.all(np.isfinite(est.tip)) and np.all(np.isfinite(est.tip_cov))
    assert (tmp_path / "live.rrd").stat().st_size > 10_000
    assert not (tmp_path / "live.journal").exists() and leftovers(tmp_path) == []


def _fields(packet: bytes) -> tuple[int, int, list[float]]:
    """(kind, stamp, values) of an encoded packet, to re-encode it with another sequence number."""
    n = int.from_bytes(packet[6:8], "little")
    return packet[5], int.from_bytes(packet[12:20], "little", signed=True), \
        np.frombuffer(packet, "<f8", n, 20).tolist()


def encode_packet_seq(kind: int, t: int, values: list[float], seq: int) -> bytes:
    return encode_packet(kind, seq, t, values)


def test_a_double_ctrl_c_while_writing_is_ignored(session, tmp_path):
    robot, rec, packets = session
    p, port = start(tmp_path, "--out", "live", "--rrd", "live.rrd")
    send_packets(packets, "127.0.0.1", port)
    wait_for_line(p.stderr, f"live: {len(packets)} packets")  # everything arrived and was tracked
    p.send_signal(signal.SIGINT)
    wait_for_line(p.stderr, "interrupted; writing outputs")  # the outputs are being written now
    p.send_signal(signal.SIGINT)
    wait_for_line(p.stderr, "SIGINT: ignored: writing what was received")
    p.send_signal(signal.SIGTERM)
    out, err = finish(p)
    assert p.returncode == 0, err
    est = read_estimates(tmp_path / "live")
    assert len(est.t_ns) == len(rec.strings)
    ref = replay_estimates(tmp_path, Path(rec.path), "replay")
    assert est.t_ns.tolist() == ref.t_ns.tolist() and np.allclose(est.tip, ref.tip, atol=1e-12)
    assert (tmp_path / "live.rrd").stat().st_size > 10_000 and leftovers(tmp_path) == []


def test_a_late_output_error_keeps_the_session_in_its_journal(session, tmp_path):
    robot, rec, packets = session
    p, port = start(tmp_path, "--out", "live", "--rrd", "live.rrd")
    send_packets(packets, "127.0.0.1", port)
    wait_for_line(p.stderr, f"live: {len(packets)} packets")
    (tmp_path / "live").mkdir()  # the output place is taken while the session runs
    p.send_signal(signal.SIGINT)
    out, err = finish(p)
    assert p.returncode == 2 and err.count("error:") == 1, err
    assert f"the {len(packets)} packets received are kept in live.journal" in err
    assert not (tmp_path / "live.rrd").exists() and leftovers(tmp_path) == []
    recovered = replay_estimates(tmp_path, tmp_path / "live.journal", "recovered")  # the documented recovery
    ref = replay_estimates(tmp_path, Path(rec.path), "replay")
    assert recovered.t_ns.tolist() == ref.t_ns.tolist()
    assert np.allclose(recovered.tip, ref.tip, atol=1e-12) and np.allclose(recovered.tip_cov, ref.tip_cov,
                                                                          rtol=1e-9, atol=1e-18)


def test_a_flood_of_10000_packets_per_second_reports_its_losses(session, tmp_path):
    robot, rec, packets = session
    names = packet_names(robot)
    flood, seq = [], 0
    for rep in range(25):  # 25 x 202 packets, half a second at 10,000/s: stamps move on by 10.1 s per repetition
        for m in rec.measurements:
            kind = 1 if m.kind == "strings" else 2
            flood.append(encode_packet(kind, seq, m.t_ns + rep * 10_100_000_000,
                                       [m.readings.get(n, np.nan) for n in names[kind]]))
            seq += 1
    gaps = set(range(500, len(flood) - 1, 251))  # the network loses these
    p, port = start(tmp_path, "--idle-timeout", "2")  # the summary alone: no output to write
    sent = send_at_rate([q for i, q in enumerate(flood) if i not in gaps], "127.0.0.1", port, 10_000)
    out, err = finish(p)
    assert p.returncode == 0, err
    received = int(out.split(" datagrams received")[0].rsplit("packets: ", 1)[1])
    lost = int(out.split(" lost (sequence numbers")[0].rsplit(", ", 1)[1])
    print(f"\nflood: {sent} sent at 10,000/s ({len(gaps)} left out), {received} received, {lost} reported lost")
    assert received + lost == len(flood) and lost >= len(gaps)
    strings = sum(1 for i, q in enumerate(flood) if i not in gaps and q[5] == 1)
    estimates = int(out.split(" estimates from ")[0].rsplit(" ", 1)[1])
    assert strings - lost <= estimates <= strings  # what arrived was all tracked


def test_a_session_without_a_valid_packet_reads_back(session, tmp_path):
    p, port = start(tmp_path, "--out", "live", "--max-packets", "3")
    send_packets([b"garbage", b"ISCR" + bytes(30), b"x" * 100], "127.0.0.1", port)
    out, err = finish(p)
    assert p.returncode == 0 and "warning: no valid strings packet received (3 packets, 3 malformed)" in err, err
    assert len(read_estimates(tmp_path / "live").t_ns) == 0  # every topic is there, with no message
    r = subprocess.run([EXE, "evaluate", "live", "--truth", str(session[1].path)], cwd=tmp_path, capture_output=True,
                       text=True, timeout=TIME_LIMIT_S)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "holds no estimates" in r.stderr


FULL_DISK = """
import errno, os, sys
import iscr_fusion.io.journal as journal
class FullDisk:  # the journal's disk fills up after the magic and 50 records
    n = 51
    def __getattr__(self, name):
        return getattr(os, name)
    def write(self, fd, data):
        if self.n <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.n -= 1
        return os.write(fd, data)
journal.os = FullDisk()
from iscr_fusion.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_a_full_disk_under_the_journal_is_reported_at_once(session, tmp_path):
    robot, rec, packets = session
    port = free_port()
    p = subprocess.Popen([sys.executable, "-c", FULL_DISK, "track", "--udp", f"127.0.0.1:{port}", "--robot", ROBOT,
                          "--out", "live", "--max-packets", str(len(packets))], cwd=tmp_path, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, preexec_fn=limits())
    wait_for_line(p.stderr, "listening on")
    send_packets(packets[:60], "127.0.0.1", port)
    line = wait_for_line(p.stderr, "error: journal")  # at once: while the session is still receiving
    assert p.poll() is None
    assert "cannot write (No space left on device) after 50 records; the session goes on without a journal" in line
    send_packets(packets[60:], "127.0.0.1", port)
    out, err = finish(p)
    assert p.returncode == 1, err  # the outputs are complete, the journal failed: not a success
    assert "journal: FAILED after 50 records (No space left on device); the session went on without it" in out
    assert len(read_estimates(tmp_path / "live").t_ns) == len(rec.strings)
    assert not (tmp_path / "live.journal").exists() and leftovers(tmp_path) == []


def test_a_forged_sender_cannot_feed_a_keyed_session(session, tmp_path):
    """The issue's attack: a second local socket sends forged packets with the next sequence
    numbers first; with --key they are dropped and counted by sender, the robot's are all taken."""
    robot, rec, packets = session
    (tmp_path / "robot.key").write_bytes(bytes(range(32)))
    key = (tmp_path / "robot.key").read_bytes()
    real = recording_packets(robot, rec.measurements, key, stream=99)
    forged = recording_packets(robot, rec.measurements, b"guessed key" * 3, stream=99)
    p, port = start(tmp_path, "--out", "live", "--key", "robot.key", "--max-packets", str(2 * len(real) + 1))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as forger, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as robot_sock:
        forger.bind(("127.0.0.1", 0))
        robot_sock.bind(("127.0.0.1", 0))
        send_packets(forged, "127.0.0.1", port, sock=forger)
        send_packets(real + real[:1], "127.0.0.1", port, sock=robot_sock)  # and one replayed
        f_port, r_port = forger.getsockname()[1], robot_sock.getsockname()[1]
    out, err = finish(p)
    assert p.returncode == 0, err
    assert f"sender 127.0.0.1:{f_port}: {len(forged)} forged" in out
    assert f"sender 127.0.0.1:{r_port}: {len(real)} accepted, 1 replayed" in out
    est = read_estimates(tmp_path / "live")
    ref = replay_estimates(tmp_path, Path(rec.path), "replay")
    assert est.t_ns.tolist() == ref.t_ns.tolist() and np.allclose(est.tip, ref.tip, atol=1e-12)


def test_allow_and_key_are_checked_before_the_session(tmp_path):
    for extra, text in ((("--allow", "10.0.0.300"), "--allow needs ADDR or ADDR/MASK"),
                        (("--key", "missing.key"), "missing.key"),
                        (("--key", "short.key"), "a key has 16 to 4096 bytes")):
        (tmp_path / "short.key").write_bytes(b"abc")
        r = subprocess.run([EXE, "track", "--udp", "127.0.0.1:0", "--robot", ROBOT, *extra], cwd=tmp_path,
                           capture_output=True, text=True, timeout=TIME_LIMIT_S)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and text in r.stderr, r.stderr
