"""Live UDP input: the receiver gives the same estimates as a bag replay; malformed packets are counted."""
from __future__ import annotations

import threading

import numpy as np

from iscr_fusion.estimation.online import OnlineSession
from iscr_fusion.estimation.replay import run_tracker
from iscr_fusion.io.bags import read_for_robot, write_simulation
from iscr_fusion.io.udp import LiveReceiver, encode_packet, recording_packets, send_packets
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
