"""Fuzzed UDP packets (hypothesis): valid packets with flipped bits, cut or grown, wrong counts,
kinds, versions and CRCs, extreme sequence numbers and stamps, and NaN/inf/1e300 values; and
sessions with a shared key: authenticated packets, forged ones (a wrong key, a tag edited),
replays of earlier packets, unauthenticated version-1 packets and senders outside the allowed
networks.  The sender gate and the decoder count every datagram and never raise; with a key
nothing but an authenticated packet reaches the EKF; what they let through, the EKF turns into
finite estimates.  (A session of them through the real CLI: ``tests/cli/test_live_reliability.py``.)"""
from __future__ import annotations

import struct
import zlib

import numpy as np
from hypothesis import strategies as st

from fuzzing import FAST, fuzz_each
from helpers import ROBOTS, matched_recording
from iscr_fusion.estimation.online import OnlineSession
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.io.udp import ACCEPTED, VERDICTS, PacketDecoder, SenderGate, encode_packet, packet_names, parse_allow
from iscr_fusion.kinematics.robot import Robot

ROBOT = Robot.from_yaml(ROBOTS / "iscr.yaml")
NAMES = packet_names(ROBOT)
_, ZS, TS = matched_recording(ROBOT, 30, 0.05, seed=11)
VALUE = st.one_of(st.floats(-0.05, 0.05), st.floats(allow_nan=True, allow_infinity=True),
                  st.sampled_from([1e300, -1e300, float("nan"), 5e-324, 0.0]))


@st.composite
def packets(draw):
    out = []
    for k in range(draw(st.integers(1, 30))):
        kind = draw(st.sampled_from([1, 2]))
        clean = [ZS[k % len(ZS)].get(n, np.nan) for n in NAMES[kind]]
        vals = [draw(VALUE) if draw(st.integers(0, 5)) == 0 else v for v in clean]
        seq = draw(st.one_of(st.just(k), st.integers(0, 2**32 - 1)))
        t = draw(st.one_of(st.just(TS[k % len(TS)] + 10**9), st.integers(-(2**63), 2**63 - 1)))
        p = bytearray(encode_packet(kind, seq, t, vals))
        how = draw(st.sampled_from(["keep", "keep", "flip", "cut", "grow", "count", "header", "recrc"]))
        if how == "flip":
            i = draw(st.integers(0, len(p) - 1))
            p[i] ^= 1 << draw(st.integers(0, 7))
        elif how == "cut":
            p = p[: draw(st.integers(0, len(p) - 1))]
        elif how == "grow":
            p += draw(st.binary(min_size=1, max_size=64))
        elif how == "count":
            struct.pack_into("<H", p, 6, draw(st.integers(0, 65535)))
        elif how == "header":
            p[4:6] = draw(st.binary(min_size=2, max_size=2))
        elif how == "recrc":  # a well-formed packet of another size or count, CRC made right
            body = bytes(p[:-4]) + draw(st.binary(max_size=24))
            struct.pack_into("<H", bytearray(body), 6, draw(st.integers(0, 40)))
            p = bytearray(body + struct.pack("<I", zlib.crc32(body)))
        out.append(bytes(p))
    out += [draw(st.binary(max_size=80)) for _ in range(draw(st.integers(0, 3)))]
    return out


KEY = b"k" * 32
ROBOT_HOST = ("127.0.0.1", 40000)
SENDERS = [ROBOT_HOST, ("127.0.0.1", 40001), ("10.0.0.7", 5000), ("::1", 6000), ("not an address", 1)]


def exercise(data: list[bytes], key: bytes | None = None,
             senders: list[tuple[str, int]] | None = None) -> None:
    gate = SenderGate(NAMES, parse_allow(None), key)
    dec = PacketDecoder(ROBOT)
    session = OnlineSession(ROBOT)  # an older message: refused and counted, as live
    accepted = []

    def decoded():
        for i, d in enumerate(data):
            sender = senders[i] if senders else ROBOT_HOST
            verdict = gate.check(d, sender)
            assert 0 <= verdict < len(VERDICTS)
            if verdict == ACCEPTED:
                accepted.append(d)
            for m in dec.decode(d, i * 1_000_000, verdict, sender):
                assert isinstance(m, Measurement) and 0 <= m.t_ns < 2**31 * 10**9
                yield m
        dec.finish()
    for _ in session.run(decoded()):
        pass
    res = session.result
    c = dec.counts
    assert c["packets"] == len(data) and sum(c[v] for v in VERDICTS[1:]) + len(accepted) == len(data)
    if key is not None:  # nothing unauthenticated reaches the decoder, let alone the EKF
        assert all(d[4] == 2 and len(d) >= 56 for d in accepted)
    assert all(np.all(np.isfinite(x)) for x in res.means) and all(np.all(np.isfinite(P)) for P in res.covs)


@st.composite
def keyed_sessions(draw):
    """An authenticated session with forged, replayed, unauthenticated and foreign packets mixed in."""
    out, senders, sent = [], [], []
    for k in range(draw(st.integers(1, 30))):
        kind = draw(st.sampled_from([1, 2]))
        vals = [ZS[k % len(ZS)].get(n, np.nan) for n in NAMES[kind]]
        t = TS[k % len(TS)] + 10**9
        how = draw(st.sampled_from(["good", "good", "good", "forged", "wrong_key", "replay", "v1", "foreign",
                                    "flip", "empty"]))
        sender = ROBOT_HOST
        if how == "good":
            p = encode_packet(kind, k, t, vals, KEY, stream=7)
            sent.append(p)
        elif how == "forged":  # a forger without the key: any tag, the next sequence number
            body = encode_packet(kind, k, t, vals, KEY, stream=7)[:-32]
            p = body + draw(st.binary(min_size=32, max_size=32))
            sender = ("127.0.0.1", 40001)
        elif how == "wrong_key":
            p = encode_packet(kind, k, draw(st.integers(0, 2**63 - 1)), vals, b"x" * 32, stream=7)
        elif how == "replay":
            p = draw(st.sampled_from(sent)) if sent else encode_packet(kind, k, t, vals, KEY, stream=7)
        elif how == "v1":
            p = encode_packet(kind, k, t, vals)
        elif how == "foreign":  # the right key from an address outside --allow
            p = encode_packet(kind, k, t, vals, KEY, stream=7)
            sender = draw(st.sampled_from(SENDERS[2:]))
        elif how == "flip":
            b = bytearray(encode_packet(kind, k, t, vals, KEY, stream=7))
            b[draw(st.integers(0, len(b) - 1))] ^= 1 << draw(st.integers(0, 7))
            p = bytes(b)
        else:
            p = b""
        out.append(p)
        senders.append(sender)
    return out, senders


def test_fuzzed_authenticated_sessions_let_only_the_robot_through():
    fuzz_each(FAST, "UDP packets with --key", keyed_sessions(), lambda ex: exercise(ex[0], KEY, ex[1]))


def test_without_a_key_authenticated_packets_are_refused_not_decoded():
    p = encode_packet(1, 0, TS[0], [ZS[0].get(n, np.nan) for n in NAMES[1]], KEY, stream=1)
    assert SenderGate(NAMES).check(p, ROBOT_HOST) == VERDICTS.index("unauthenticated")


def fuzz(cfg, name):
    return fuzz_each(cfg, name, packets(), exercise)


def test_fuzzed_packets_are_counted_and_never_crash_the_tracker():
    fuzz(FAST, "UDP packets")

