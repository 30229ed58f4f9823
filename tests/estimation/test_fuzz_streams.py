"""Fuzzed measurement streams (hypothesis): names known and unknown, NaN/inf, huge and ill-typed
readings, stamps that repeat, go backwards or are extreme, empty and long messages.  The EKF,
the static solve and the smoother each give finite estimates or one ``IscrFusionError``; never a
traceback, a hang or an allocation past the bounds of ``fuzzing.bounded``.  The smoother refuses
repeated or backward stamps, so it also runs on the stream after the bag reader's stamp policy,
where it must give estimates or the one line of ``smooth`` (``cli.common.gtsam_errors``: no strings
message is left, or gtsam finds the graph ill-posed)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import strategies as st

from fuzzing import FAST, fuzz_each
from helpers import ROBOTS, matched_recording
from iscr_fusion.cli.common import gtsam_errors
from iscr_fusion.errors import IscrFusionError
from iscr_fusion.estimation.replay import run_static, run_tracker
from iscr_fusion.estimation.smoother import Smoother
from iscr_fusion.estimation.types import Measurement, sorted_by_time
from iscr_fusion.io.checks import audit_stamps
from iscr_fusion.kinematics.robot import Robot

ROBOT = Robot.from_yaml(ROBOTS / "iscr.yaml")
XS, ZS, TS = matched_recording(ROBOT, 40, 0.05, seed=7)
NAMES = sorted(ROBOT.sensor_names)
READING = st.one_of(st.floats(-0.05, 0.05), st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e300, -1e300, 1e-320, 0.0, 10.0,
                                     10**30, True, "0.01", None, [0.01], 1j]))
STAMP = st.one_of(st.integers(0, 2_000_000_000), st.sampled_from([0, -1, -10**18, 2**62, 2**63 - 1, -(2**63)]))


@st.composite
def streams(draw):
    n = draw(st.integers(0, 40))
    out = []
    for k in range(n):
        base = draw(st.sampled_from(["clean", "clean", "mutated", "random"]))
        t = TS[k % len(TS)] if draw(st.booleans()) else draw(STAMP)
        kind = draw(st.sampled_from(["strings", "strings", "joints", "other"]))
        clean = ZS[k % len(ZS)]
        if base == "clean":
            names = ROBOT.string_names if kind == "strings" else [n for n in NAMES if n not in ROBOT.string_names]
            readings = {nm: clean[nm] for nm in names}
        else:
            readings = {} if base == "random" else {nm: clean[nm] for nm in NAMES}
            for _ in range(draw(st.integers(0, 6))):
                name = draw(st.one_of(st.sampled_from(NAMES), st.text(max_size=6)))
                readings[name] = draw(READING)
        out.append(Measurement(int(t), kind, readings))
    return out


def finite(res) -> None:
    assert all(np.all(np.isfinite(x)) for x in res.means) and all(np.all(np.isfinite(P)) for P in res.covs)


def exercise(msgs: list[Measurement], smoother: bool) -> None:
    finite(run_tracker(ROBOT, msgs))
    finite(run_static(ROBOT, msgs))
    if smoother:
        try:  # repeated or backward stamps are refused with one line ...
            with gtsam_errors():
                finite(Smoother(ROBOT).smooth(msgs))
        except IscrFusionError:
            pass
        # ... and the bag reader's stamp policy (datasets/README.md section 3) removes them; gtsam's
        # RuntimeError (an ill-posed graph, e.g. two states 1 ns apart) is the CLI's one line
        with gtsam_errors():
            finite(Smoother(ROBOT).smooth(sorted_by_time(audit_stamps(msgs)[0])))


def fuzz(cfg, name, smoother):
    return fuzz_each(cfg, name, streams(), lambda msgs: exercise(msgs, smoother))


def test_fuzzed_streams_give_finite_estimates_or_one_error():
    fuzz(FAST, "measurement streams (EKF, static, smoother)", smoother=True)



@st.composite
def faulty_streams(draw):
    """The clean stream with faulty sensors (issue 23): stuck at a reading, at or beyond the bound,
    jumping, drifting, from a drawn message on; the isolation periods must name known sensors."""
    from iscr_fusion.estimation.models import SensorSuite, StateLayout
    bound = SensorSuite(StateLayout(ROBOT)).bound
    msgs = [Measurement(t, "strings", {n: z[n] for n in ROBOT.string_names}) for t, z in zip(TS, ZS)] + \
        [Measurement(t, "joints", {n: z[n] for n in NAMES if n not in ROBOT.string_names}) for t, z in zip(TS, ZS)]
    msgs = sorted_by_time(msgs)
    for _ in range(draw(st.integers(1, 4))):
        name = draw(st.sampled_from(NAMES))
        start = draw(st.integers(0, len(msgs) - 1))
        kind = draw(st.sampled_from(["stuck", "bound", "beyond", "jump", "drift"]))
        size = draw(st.floats(-1.0, 1.0))
        held = None
        for k in range(start, len(msgs)):
            r = msgs[k].readings
            if name not in r:
                continue
            held = r[name] if held is None else held
            r[name] = {"stuck": held, "bound": bound[name] * (1 if size >= 0 else -1),
                       "beyond": bound[name] * 1.5, "jump": r[name] + 0.01 * size,
                       "drift": r[name] + 0.001 * size * (k - start)}[kind]
    return msgs


def exercise_faults(msgs: list[Measurement]) -> None:
    from iscr_fusion.estimation.online import OnlineSession
    s = OnlineSession(ROBOT)
    for _ in s.run(msgs):
        pass
    finite(s.result)
    assert {p.name for p in s.tracker.faults.intervals()} <= set(NAMES)
    finite(run_static(ROBOT, msgs))
    with gtsam_errors():
        finite(Smoother(ROBOT).smooth(msgs))


def test_fuzzed_sensor_faults_give_finite_estimates():
    fuzz_each(FAST, "faulty sensors (EKF, static, smoother)", faulty_streams(), exercise_faults)


def test_a_smoother_without_strings_messages_gives_one_error():
    """Found by the fuzzer: joints readings and no strings message (no state to attach them to)."""
    joints = [n for n in NAMES if n not in ROBOT.string_names]
    for msgs in ([], [Measurement(TS[0], "joints", {n: ZS[0][n] for n in joints})]):
        with pytest.raises(IscrFusionError, match="no strings message"):
            Smoother(ROBOT).smooth(msgs)
