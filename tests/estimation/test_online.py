"""The online session (estimation/online.py): the estimate rule, bounded memory, the warning policy
(nothing swallowed across a yield), and every transport going through it."""
from __future__ import annotations

import ast
import warnings

import numpy as np
import pytest

from helpers import ROOT, matched_recording
from iscr_fusion.estimation.online import OnlineSession
from iscr_fusion.estimation.replay import run_tracker
from iscr_fusion.estimation.tracker import OlderMessageWarning, Tracker, TrackerParams
from iscr_fusion.estimation.types import Measurement

PKG = ROOT / "iscr_fusion"


def messages(robot, n=40, seed=7):
    """Strings messages with a joints message at the same stamp after every other one."""
    _, zs, ts = matched_recording(robot, n, 0.02, seed=seed)
    out = []
    for k, (z, t) in enumerate(zip(zs, ts)):
        out.append(Measurement(int(t), "strings", {n: v for n, v in z.items() if n != "j1"}))
        if k % 2 == 0:
            out.append(Measurement(int(t), "joints", {"j1": z["j1"] + 1e-4}))
    return out


def test_the_estimate_of_a_strings_message_includes_the_joints_of_its_stamp(iscr):
    ms = messages(iscr)
    session = OnlineSession(iscr)
    tr = Tracker(iscr)  # the same filter fed by hand
    after = {}
    for m in ms:
        after[m.t_ns] = tr.fuse(m).mean
        fed = session.feed(m)
        if m.kind == "strings":
            assert session.pending_stamp == m.t_ns
        if fed.final is not None:
            assert fed.final.t_ns != m.t_ns and np.array_equal(fed.final.mean, after[fed.final.t_ns])
    last = session.flush()
    assert last is not None and session.pending_stamp is None and session.flush() is None
    res = session.finish()
    assert res.t_ns == sorted({m.t_ns for m in ms})
    assert all(np.array_equal(x, after[t]) for t, x in zip(res.t_ns, res.means))  # after the joints too
    assert res.counts["updates"] == len(ms) and len(res.nis) == len(ms)
    again = run_tracker(iscr, ms)
    assert again.t_ns == res.t_ns and all(np.array_equal(a, b) for a, b in zip(again.means, res.means))


def test_a_session_that_keeps_nothing_gives_the_same_estimates(iscr):
    ms = messages(iscr)
    held = run_tracker(iscr, ms)
    session = OnlineSession(iscr, keep=False)
    streamed = list(session.run(ms))
    res = session.result
    assert res.t_ns == [] and res.means == [] and res.nis == [] and res.measured == []
    assert res.n_estimates == len(streamed) == len(held.t_ns) and res.nis_tally.count == len(held.nis)
    assert [e.t_ns for e in streamed] == held.t_ns
    assert all(np.array_equal(e.mean, x) and np.array_equal(e.cov, P) for e, x, P in zip(streamed, held.means, held.covs))


def test_restart_drops_the_pending_estimate_and_returns_to_the_prior(iscr):
    ms = messages(iscr, 6)
    session = OnlineSession(iscr)
    for m in ms[:3]:
        session.feed(m)
    assert session.pending_stamp is not None
    session.restart()
    x0, P0 = session.tracker.layout.prior()
    assert session.pending_stamp is None and session.tracker.t_ns is None
    assert np.array_equal(session.tracker.ekf.x, x0) and np.array_equal(session.tracker.ekf.P, P0)


def test_an_older_message_is_counted_by_the_session_and_warned_about_by_a_bare_tracker(iscr):
    ms = messages(iscr, 6)
    old = Measurement(ms[0].t_ns, "strings", ms[0].readings)
    session = OnlineSession(iscr)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning would fail here
        out = list(session.run([*ms, old]))
    assert session.result.counts["refused"] == 1 and len(out) == len({m.t_ns for m in ms})
    tr = Tracker(iscr)
    for m in ms:
        tr.fuse(m)
    with pytest.warns(OlderMessageWarning, match="older than the last one"):
        assert tr.fuse(old).refused
    assert issubclass(OlderMessageWarning, RuntimeWarning)


def overflow():
    return np.float64(1e308) * 10  # numpy: "overflow encountered in scalar multiply"


def test_a_warning_raised_while_a_consumer_runs_reaches_the_user(iscr):
    """Nothing holds a warnings filter open across a yield: the consumer's own overflow warning is seen
    inside the session's loop, the streamed smoother's and the held replay's callback."""
    from iscr_fusion.estimation.smoother import Smoother
    from iscr_fusion.estimation.types import RunResult
    ms = messages(iscr, 12)
    with pytest.warns(RuntimeWarning, match="overflow"):
        for _ in OnlineSession(iscr, keep=False).run(ms):
            overflow()
    sm = Smoother(iscr)
    with pytest.warns(RuntimeWarning, match="overflow"):
        for _ in sm.smooth_stream(ms, 0.1, RunResult("s", [], [], [], 0, [])):
            overflow()
    with pytest.warns(RuntimeWarning, match="overflow"):
        run_tracker(iscr, ms, progress=lambda done, total: overflow())


def test_no_warnings_filter_is_held_across_a_yield_anywhere():
    """No generator of the package yields inside ``warnings.catch_warnings()`` (read from the source)."""
    offenders = []
    for path in PKG.rglob("*.py"):
        if "data" in path.relative_to(ROOT).parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.With):
                continue
            if not any("catch_warnings" in ast.unparse(item.context_expr) for item in node.items):
                continue
            if any(isinstance(n, (ast.Yield, ast.YieldFrom)) for b in node.body for n in ast.walk(b)):
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert offenders == []


def imported_names(path):
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.Name):
            names.add(node.id)
        elif isinstance(node, ast.Attribute):
            names.add(node.attr)
    return names


@pytest.mark.parametrize("module", ["io/udp.py", "ros/node.py", "estimation/smoother.py", "estimation/replay.py",
                                    "cli/commands/track.py"])
def test_every_transport_goes_through_the_session(module):
    """The UDP receiver, the ROS node, the streamed smoother, track's replay and the track command
    neither build nor run a Tracker: they feed an OnlineSession."""
    names = imported_names(PKG / module)
    assert "OnlineSession" in names
    assert "Tracker" not in names and "EstimateRecorder" not in names and "fuse" not in names, module


def test_tracker_params_build_the_session_tracker(iscr):
    p = TrackerParams(motion="constant_velocity", gate=None, iterations=2, adaptive=True)
    session = OnlineSession(iscr, p)
    tr = session.tracker
    assert tr.params is p and tr.layout.motion == "constant_velocity" and tr.adaptive is not None
    assert tr.health.config is p.health
