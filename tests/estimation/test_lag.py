"""The fixed-lag smoother beside the EKF (``track --lag S``): one online session, the smoothed stream
equal to ``smooth --window S``, each state emitted once when it is S old, bounded window, more
accurate than the EKF on a Cosserat-truth recording, and a window that shortens when it cannot
keep up."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import tip_rms
from iscr_fusion.estimation.online import LagBudget, OnlineSession, SmoothedState
from iscr_fusion.estimation.smoother import FixedLagSmoother, Smoother
from iscr_fusion.estimation.tracker import TrackerParams, TrackEstimate
from iscr_fusion.estimation.types import Measurement, RunResult, sorted_by_time
from iscr_fusion.simulation.scenario import Scenario
from iscr_fusion.simulation.simulate import simulate

SCENARIOS = __import__("helpers").ROOT / "datasets" / "scenarios"


def measurements(sim):
    return sorted_by_time([Measurement(t, "strings", d) for t, d in sim.strings]
                          + [Measurement(t, "joints", d) for t, d in sim.joints])


def session(robot, lag, motion="random_walk", budget=None, keep=False):
    return OnlineSession(robot, TrackerParams(motion=motion), keep=keep,
                         smoother=FixedLagSmoother(robot, lag, motion), budget=budget)


def split(items):
    ekf = [e for e in items if isinstance(e, TrackEstimate)]
    sm = [e for e in items if isinstance(e, SmoothedState)]
    assert len(ekf) + len(sm) == len(items)
    return ekf, sm


@pytest.fixture(scope="module")
def recording(iscr):
    sim = simulate(iscr, duration=3.0, rate=40.0, seed=21, joint_rate=25.0, outlier_rate=0.02)
    return sim, measurements(sim)


@pytest.mark.parametrize(("motion", "lag"), [("random_walk", 0.1), ("constant_velocity", 0.5)])
def test_the_live_smoothed_stream_is_smooth_window(iscr, recording, motion, lag):
    """The session's smoothed estimates (fed one message at a time, beside its EKF) are what the
    offline windowed smoother (``smooth --window S``) reports for each state: same stamps, means and
    marginal covariances to 1e-6 (they run the same code: measured equal to the last bit)."""
    _, ms = recording
    ekf, live = split(list(session(iscr, lag, motion).run(ms)))
    off = list(Smoother(iscr, motion=motion).smooth_stream(ms, lag, RunResult("s", [], [], [], 0, [])))
    assert [s.t_ns for s in live] == [s.t_ns for s in off] == [e.t_ns for e in ekf]
    assert all(s.smoothed for s in live) and not any(s.smoothed for s in off)
    dm = max(np.abs(a.mean - b.mean).max() for a, b in zip(live, off))
    dc = max(np.abs(a.cov - b.cov).max() for a, b in zip(live, off))
    assert dm < 1e-6 and dc < 1e-6, (dm, dc)
    # and the EKF's stream is the EKF alone's: the smoother changes nothing of it
    alone = [e for e in OnlineSession(iscr, TrackerParams(motion=motion), keep=False).run(ms)]
    assert all(np.array_equal(a.mean, b.mean) and np.array_equal(a.cov, b.cov) for a, b in zip(ekf, alone))
    assert all(np.all(np.linalg.eigvalsh(s.cov) > 0) and np.array_equal(s.cov, s.cov.T) for s in live)


def test_each_state_leaves_the_window_once_when_it_is_lag_old(iscr, recording):
    """A smoothed estimate comes out right after the EKF estimate of the first strings message more
    than S after it (stamped with its own measurement time), never before; the rest at the end."""
    _, ms = recording
    lag = 0.2
    items = list(session(iscr, lag).run(ms))
    newest = None
    last_strings = max(m.t_ns for m in ms if m.kind == "strings")
    for e in items:
        if isinstance(e, TrackEstimate):
            newest = e.t_ns
            continue
        assert newest is not None and newest >= e.t_ns
        behind = (newest - e.t_ns) * 1e-9
        if newest != last_strings:  # before the end: S old, by at most a couple of message intervals
            assert lag - 1e-9 <= behind < lag + 2.5 / 40.0, behind  # (the rule compares float seconds)
    assert len({e.t_ns for e in items if isinstance(e, SmoothedState)}) == sum(m.kind == "strings" for m in ms)


def test_the_window_is_bounded(iscr):
    """The work per message does not grow with the stream: the smoother's window never holds more
    than the states of S seconds (plus the one being added), however long the stream."""
    sim = simulate(iscr, duration=5.0, rate=50.0, seed=3)
    ms = measurements(sim)
    s = session(iscr, 0.2)
    sizes = []
    for m in ms:
        s.feed(m)
        s.smoothed()
        sizes.append(s.smoother.states_in_window)
        assert len(s.smoother._times) <= s.smoother.states_in_window + 3  # memory bounded too
        assert len(s.smoother.fls.timestamps()) <= 0.2 * 50 + 2
    assert max(sizes) <= 0.2 * 50 + 2 and max(sizes[len(sizes) // 2:]) == max(sizes[: len(sizes) // 2])


@pytest.mark.slow
def test_the_smoothed_stream_beats_the_ekf_on_a_cosserat_rod(iscr, capsys):
    """On a Cosserat-truth recording (not the modal model) the fixed-lag smoother's tip is more
    accurate than the EKF's on the same messages; the ratio is printed."""
    sim = simulate(iscr, duration=6.0, rate=25.0, seed=9, truth="cosserat",
                   scenario=Scenario.from_yaml(SCENARIOS / "tip_load.yaml"))
    ms = measurements(sim)
    out = {}
    for lag in (0.2, 0.5):
        ekf, sm = split(list(session(iscr, lag).run(ms)))
        e_ekf = tip_rms(iscr, [e.mean for e in ekf], sim.truth_tip)
        e_sm = tip_rms(iscr, [e.mean for e in sm], sim.truth_tip)
        out[lag] = (e_ekf, e_sm)
        with capsys.disabled():
            print(f"\n  cosserat tip RMS, lag {lag:g} s: smoothed {1e3 * e_sm:.3f} mm, EKF {1e3 * e_ekf:.3f} mm, "
                  f"ratio {e_sm / e_ekf:.3f}")
        assert e_sm < e_ekf, (lag, e_sm, e_ekf)
    assert out[0.5][1] <= out[0.2][1] * 1.05  # a longer window is no worse


def test_a_smoother_that_cannot_keep_up_shortens_its_window(iscr, recording):
    """With a budget it cannot meet (no time at all for smoothing), the window is halved every
    ``settle`` messages down to its floor, each change recorded; every state still comes out once,
    and the EKF's stream is unchanged."""
    _, ms = recording
    budget = LagBudget(share=0.0, settle=20, min_window_s=0.05)
    s = session(iscr, 0.4, budget=budget)
    ekf, sm = split(list(s.run(ms)))
    assert s.smoother.window_s == 0.05
    assert len(s.lag_changes) == 3 and s.lag_changes[0].startswith("window 0.4 s -> 0.2 s")
    assert [e.t_ns for e in sm] == [e.t_ns for e in ekf]
    assert "0.4 s -> 0.2 s" in s.result.info["fixed-lag window"]
    alone = list(OnlineSession(iscr, keep=False).run(ms))
    assert all(np.array_equal(a.mean, b.mean) for a, b in zip(ekf, alone))
    # a budget it meets changes nothing
    s2 = session(iscr, 0.4, budget=LagBudget(share=1e9))
    split(list(s2.run(ms)))
    assert s2.smoother.window_s == 0.4 and not s2.lag_changes


def test_a_restart_starts_the_window_again(iscr, recording):
    """``restart`` (a new recording, a failed transport) empties the smoother's window too: the
    second pass gives what a fresh session gives."""
    _, ms = recording
    s = session(iscr, 0.2)
    for m in ms[:40]:
        s.feed(m)
        s.smoothed()
    s.restart()
    again = [e for e in s.run(ms) if isinstance(e, SmoothedState)]
    fresh = [e for e in session(iscr, 0.2).run(ms) if isinstance(e, SmoothedState)]
    assert [e.t_ns for e in again] == [e.t_ns for e in fresh]
    assert max(np.abs(a.mean - b.mean).max() for a, b in zip(again, fresh)) < 1e-9


def test_the_summary_reports_both_streams(iscr, recording):
    _, ms = recording
    s = session(iscr, 0.2)
    n = sum(1 for _ in s.run(ms))
    k = sum(m.kind == "strings" for m in ms)
    assert n == 2 * k
    line = s.result.info["fixed-lag smoother"]
    assert line.startswith(f"{k} smoothed estimates beside the EKF's {k}, lag 0.2 s") and "ms per update" in line
    assert s.result.info["fixed-lag window"] == "0.2 s throughout"


def test_a_smoothing_thread_gives_the_same_stream(iscr, recording):
    """The node's smoothing thread (fed from another thread, notified after every message) gives the
    stream the synchronous session gives, in order, and leaves the switch interval as it was."""
    import sys

    from iscr_fusion.estimation.online import SmoothingThread
    _, ms = recording
    before = sys.getswitchinterval()
    s = session(iscr, 0.2)
    got: list = []
    worker = SmoothingThread(s, got.extend)
    assert sys.getswitchinterval() == pytest.approx(5e-4)
    for m in ms:
        s.feed(m)
        worker.notify()
    worker.stop()
    assert sys.getswitchinterval() == before and worker.failed is None
    s.flush()
    got += s.end_smoothing()
    want = [e for e in session(iscr, 0.2).run(ms) if isinstance(e, SmoothedState)]
    assert [e.t_ns for e in got] == [e.t_ns for e in want]
    assert max(np.abs(a.mean - b.mean).max() for a, b in zip(got, want)) == 0.0
