"""Live sessions survive: a 1e300 packet, bad stamps, a double Ctrl-C and a late output error each
leave a complete output of what was received; a 10,000 packets/s flood reports its losses; a
session without a valid packet writes a bag that reads back.  Every run is the real CLI under
the 2 GB address-space limit; the tests synchronise on the lines it prints."""
from __future__ import annotations

import signal
import socket
import subprocess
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
