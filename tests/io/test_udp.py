"""Live UDP input: the receiver gives the same estimates as a bag replay; malformed packets are counted."""
from __future__ import annotations

import socket
import threading

import numpy as np

from iscr_fusion.estimation.clock import StampClock
from iscr_fusion.estimation.online import OnlineSession
from iscr_fusion.estimation.replay import run_tracker
from iscr_fusion.io.bags import read_for_robot, write_simulation
from iscr_fusion.io.udp import (
    LiveReceiver,
    ReplayWindow,
    SenderGate,
    encode_packet,
    packet_names,
    parse_allow,
    recording_packets,
    send_packets,
)
from iscr_fusion.simulation.simulate import simulate


def test_live_udp_matches_bag_replay(iscr, tmp_path):
    sim = simulate(iscr, duration=2.0, rate=50.0, seed=8, dropout_rate=0.02)
    write_simulation(sim, tmp_path / "b")
    rec = read_for_robot(tmp_path / "b", iscr)
    replay = run_tracker(iscr, rec.measurements)
    rx = LiveReceiver(iscr, "127.0.0.1", 0)
    session = OnlineSession(iscr)
    packets = recording_packets(iscr, rec.measurements)
    good = packets[0]
    junk = [b"hello", good[:-1], good[:-4] + b"\x00\x00\x00\x00", b"XXXX" + good[4:],
            encode_packet(1, 0, 5, [0.0] * 3)]
    mixed = packets[:10] + junk + packets[10:]
    box = {}
    th = threading.Thread(target=lambda: box.setdefault("res", rx.run(session, max_packets=len(mixed), idle_timeout=5.0)))
    th.start()
    send_packets(mixed, "127.0.0.1", rx.port)
    th.join(30)
    live = box["res"]
    assert rx.counts["malformed"] == len(junk) and rx.counts["packets"] == len(mixed)
    assert live.t_ns == replay.t_ns
    assert np.allclose(np.array(live.means), np.array(replay.means), atol=1e-12, rtol=0)
    assert np.allclose(np.array(live.covs), np.array(replay.covs), atol=1e-15, rtol=1e-9)


KEY = bytes(range(32))


def _session(iscr, tmp_path, seed=8):
    sim = simulate(iscr, duration=2.0, rate=50.0, seed=seed)
    write_simulation(sim, tmp_path / "b")
    return read_for_robot(tmp_path / "b", iscr)


def _receive(iscr, sends, n, **kw):
    """Run a receiver for ``n`` datagrams while ``sends()`` sends them; the result and the receiver."""
    rx = LiveReceiver(iscr, "127.0.0.1", 0, **kw)
    box = {}
    th = threading.Thread(target=lambda: box.setdefault("res", rx.run(OnlineSession(iscr), max_packets=n,
                                                                      idle_timeout=5.0)))
    th.start()
    sends(rx.port)
    th.join(30)
    return box["res"], rx


def _socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def test_a_forged_sender_and_replays_are_dropped_and_counted_by_sender(iscr, tmp_path):
    rec = _session(iscr, tmp_path)
    replay = run_tracker(iscr, rec.measurements)
    real = recording_packets(iscr, rec.measurements, KEY, stream=5)
    forged = [p[:-32] + bytes(32) for p in real]  # the next sequence numbers, sent first, tag unknown
    names = packet_names(iscr)
    v1 = [encode_packet(1 if m.kind == "strings" else 2, k, m.t_ns + 1,  # unauthenticated (version 1): lies
                        [0.004] * len(names[1 if m.kind == "strings" else 2])) for k, m in enumerate(rec.measurements)]
    robot, forger = _socket(), _socket()
    f_port, r_port = forger.getsockname()[1], robot.getsockname()[1]

    def sends(port):
        send_packets(forged[:50], "127.0.0.1", port, sock=forger)
        send_packets(v1[:20], "127.0.0.1", port, sock=forger)
        send_packets(real, "127.0.0.1", port, sock=robot)
        send_packets(real[100:110], "127.0.0.1", port, sock=robot)  # replayed
    n = 50 + 20 + len(real) + 10
    live, rx = _receive(iscr, sends, n, key=KEY)
    robot.close(), forger.close()
    c = rx.counts
    assert c["packets"] == n and c["forged"] == 50 and c["unauthenticated"] == 20 and c["replayed"] == 10
    assert c["lost"] == 0 and c["malformed"] == 0
    assert live.t_ns == replay.t_ns and np.allclose(np.array(live.means), np.array(replay.means), atol=1e-12)
    faults = rx.recording.faults
    assert faults[f"sender 127.0.0.1:{f_port} forged"] == 50
    assert faults[f"sender 127.0.0.1:{f_port} unauthenticated"] == 20
    assert faults[f"sender 127.0.0.1:{r_port} replayed"] == 10
    assert faults[f"sender 127.0.0.1:{r_port} accepted"] == len(real)


def test_without_a_key_a_sender_outside_allow_is_dropped(iscr, tmp_path):
    rec = _session(iscr, tmp_path)
    packets = recording_packets(iscr, rec.measurements)
    rx = LiveReceiver(iscr, "127.0.0.1", 0, allow=parse_allow(["10.1.2.0/24"]))
    send_packets(packets, "127.0.0.1", rx.port)  # queued by the kernel before the receiver starts
    live = rx.run(OnlineSession(iscr), max_packets=1, idle_timeout=0.5)  # ends idle: refused ones do not count
    assert rx.counts["not_allowed"] == len(packets) and live.t_ns == []
    assert len(rx.gate.allow) == 1 and rx.gate.allowed("10.1.2.99") and not rx.gate.allowed("10.1.3.1")
    assert SenderGate(packet_names(iscr)).allowed("::1") and not SenderGate(packet_names(iscr)).allowed("10.1.2.3")


def test_a_replayed_packet_without_a_key_is_dropped(iscr, tmp_path):
    rec = _session(iscr, tmp_path)
    packets = recording_packets(iscr, rec.measurements)
    stream = packets[:30] + [packets[10], packets[29]] + packets[30:]
    live, rx = _receive(iscr, lambda port: send_packets(stream, "127.0.0.1", port), len(stream))
    assert rx.counts["replayed"] == 2 and rx.counts["lost"] == 0
    assert live.t_ns == run_tracker(iscr, rec.measurements).t_ns


def test_one_packet_stamped_2_31_s_changes_nothing(iscr, tmp_path):
    """Before, one valid packet stamped 2^31 - 1 s made the EKF refuse every later real one."""
    rec = _session(iscr, tmp_path)
    replay = run_tracker(iscr, rec.measurements)
    names = packet_names(iscr)
    far = (2**31 - 1) * 10**9
    for where in (0, 40):  # the very first packet, and one in the middle
        ms = rec.measurements
        packets = (recording_packets(iscr, ms[:where]) +
                   [encode_packet(1, where, far, [0.0] * len(names[1]))] +
                   recording_packets(iscr, ms[where:], first_seq=where + 1))
        live, rx = _receive(iscr, lambda port: send_packets(packets, "127.0.0.1", port), len(packets))
        assert rx.counts["lost"] == 0 and rx.decoder.faults()["implausible_stamp"] == 1
        assert live.t_ns == replay.t_ns
        assert np.allclose(np.array(live.means), np.array(replay.means), atol=1e-12, rtol=0)


def test_zero_length_datagrams_are_counted_malformed(iscr, tmp_path):
    rec = _session(iscr, tmp_path)
    packets = recording_packets(iscr, rec.measurements)[:20]
    stream = [b""] * 5 + packets[:10] + [b""] * 3 + packets[10:]
    live, rx = _receive(iscr, lambda port: send_packets(stream, "127.0.0.1", port), len(stream))
    assert rx.counts["packets"] == len(stream) and rx.counts["malformed"] == 8
    assert rx.recording.faults["sender 127.0.0.1:" + str(next(iter(rx.decoder.senders)).rsplit(":", 1)[1])
                                + " malformed"] == 8


def test_the_stamp_clock_holds_the_start_and_follows_a_real_jump():
    clock = StampClock(lambda t: t)
    s = 10**9
    assert clock.offer(5 * s, 0) == []  # held until another agrees
    assert clock.offer(2**40 * s, 1) == []  # disagrees: held too
    assert clock.offer(5 * s + s // 10, 2) == [5 * s, 5 * s + s // 10]  # agrees with the first
    assert clock.counts["implausible_stamp"] == 1
    assert clock.offer(100 * s, 3) == []  # one packet far ahead: dropped
    assert clock.offer(5 * s + s // 5, 4) == [5 * s + s // 5]
    jumped = [clock.offer((500 + k) * s // 10, 5 + k) for k in range(3)]  # the sender's clock really jumped
    assert jumped == [[], [], [(502 * s) // 10]] and clock.counts["clock_jumps"] == 1
    assert clock.counts["implausible_stamp"] == 4  # the first one, the one far ahead, two before the jump
    late = 6 * 10**10  # an outage of 60 s: the stamps moved on with the arrival clock
    assert clock.offer((502 * s) // 10 + late, 7 + late) == [(502 * s) // 10 + late]


def test_one_packet_far_ahead_in_sequence_cannot_make_the_real_ones_replays():
    w = ReplayWindow(confirm_far=True)  # version 1
    assert all(w.admit(k) for k in range(100))
    assert not w.admit(100 + 2**30)  # one forged number far ahead: dropped, the window stays
    assert all(w.admit(k) for k in range(100, 200))
    assert not w.admit(150) and not w.admit(5)  # seen
    assert all(w.admit(k) for k in range(200, 5000))
    assert [w.admit(k) for k in (0, 1, 2, 1)] == [False, True, True, False]  # restarted: one dropped
    authenticated = ReplayWindow()  # version 2: a new stream id on restart; far ahead is an outage
    assert all(authenticated.admit(k) for k in range(10)) and authenticated.admit(10 + 5000)
    assert not authenticated.admit(9) and not authenticated.admit(0)


def test_a_sender_that_restarts_its_numbers_goes_on(iscr, tmp_path):
    rec = _session(iscr, tmp_path)
    ms = rec.measurements
    packets = recording_packets(iscr, ms[:60], first_seq=5000) + recording_packets(iscr, ms[60:])
    live, rx = _receive(iscr, lambda port: send_packets(packets, "127.0.0.1", port), len(packets))
    assert rx.counts["replayed"] == 1 and rx.counts["lost"] == 0  # the first one after the restart
    assert len(live.t_ns) >= len(run_tracker(iscr, ms).t_ns) - 1
