"""Fuzzed UDP packets (hypothesis): valid packets with flipped bits, cut or grown, wrong counts,
kinds, versions and CRCs, extreme sequence numbers and stamps, and NaN/inf/1e300 values.  The
decoder counts every one and never raises; what it lets through, the EKF turns into finite
estimates.  (A session of them through the real CLI: ``tests/cli/test_live_reliability.py``.)"""
from __future__ import annotations

import struct
import zlib

import numpy as np
from hypothesis import strategies as st

from fuzzing import FAST, fuzz_each
from helpers import ROBOTS, matched_recording
from iscr_fusion.estimation.online import OnlineSession
from iscr_fusion.estimation.types import Measurement
from iscr_fusion.io.udp import PacketDecoder, encode_packet, packet_names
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


def exercise(data: list[bytes]) -> None:
    dec = PacketDecoder(ROBOT)
    session = OnlineSession(ROBOT)  # an older message: refused and counted, as live

    def decoded():
        for d in data:
            m = dec.decode(d)
            if m is not None:
                assert isinstance(m, Measurement) and 0 <= m.t_ns < 2**31 * 10**9
                yield m
    for _ in session.run(decoded()):
        pass
    res = session.result
    c = dec.counts
    assert c["packets"] == len(data) and c["malformed"] <= len(data)
    assert all(np.all(np.isfinite(x)) for x in res.means) and all(np.all(np.isfinite(P)) for P in res.covs)


def fuzz(cfg, name):
    return fuzz_each(cfg, name, packets(), exercise)


def test_fuzzed_packets_are_counted_and_never_crash_the_tracker():
    fuzz(FAST, "UDP packets")

