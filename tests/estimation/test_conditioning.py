"""Weakly observable directions: found, reported, pinned; the constant-velocity smoother stays
determined along them and names the state it cannot marginalise."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from helpers import ROBOTS
from iscr_fusion.errors import EstimationError
from iscr_fusion.estimation.models import StateLayout
from iscr_fusion.estimation.smoother import Smoother
from iscr_fusion.estimation.types import Measurement, sorted_by_time
from iscr_fusion.estimation.weak import conditioning_directions, pin_weak_directions, weak_directions
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.simulate import simulate


def strings_only(robot, seconds=4.0, rate=20.0):
    sim = simulate(robot, duration=seconds, rate=rate, seed=3, truth="modal")
    return sorted_by_time([Measurement(t, "strings", d) for t, d in sim.strings]
                          + [Measurement(t, "joints", {k: v for k, v in d.items() if "/t" not in k})
                             for t, d in sim.joints])


def test_unobserved_directions_are_found_from_the_sensors_that_report(iscr):
    assert not [d for d in weak_directions(iscr) if d.kind == "unobserved"]  # tendons see every mode
    ms = strings_only(iscr, 1.0)
    dirs = [d for d in weak_directions(iscr, ms) if d.kind == "unobserved"]
    assert [d.segment for d in dirs] == ["seg1", "seg2"]
    for d in dirs:  # analyze's unseen direction: -0.82 cx0 + 0.57 cx1
        c = d.vector[iscr.slices[d.segment]]
        assert abs(abs(c[0]) - 0.82) < 0.02 and abs(abs(c[1]) - 0.57) < 0.02 and d.component == 0
        assert "unobserved by the readings to first order" in d.describe()


def test_twist_unseen_by_parallel_strings_is_dropped_by_the_pin(tmp_path):
    d = yaml.safe_load((ROBOTS / "single_segment.yaml").read_text())
    for p in d["chain"][0]["strings"]:
        if p["routing"] == "helical":
            p["routing"] = "parallel"
            del p["turns"]
    robot = Robot.from_dict(d)
    dirs = weak_directions(robot)
    twist = [w for w in dirs if w.kind == "unobserved" and w.component == 2]
    assert twist and abs(twist[0].vector[robot.slices["seg1"]][-1]) > 0.99
    pinned, notes = pin_weak_directions(robot)
    assert pinned.segment("seg1").modes == (3, 3, 0) and any("dropped mode twist" in n for n in notes)
    assert any("not pinned (it mixes components" in n for n in notes)  # the cx2/cy2 mix is only reported


def test_constant_velocity_smoother_converges_with_an_unobserved_mode(iscr):
    ms = strings_only(iscr, 4.0)
    sm = Smoother(iscr, motion="constant_velocity")
    res = sm.smooth(ms)
    assert res.info["iterations"].endswith("(converged)") and "2 direction(s)" in res.info["conditioning"]
    assert all(np.all(np.linalg.eigvalsh(P) > 0) for P in res.covs)
    # the conditioning adds no readings: chi2/dof is over the measurement factors only
    assert res.counts["readings"] == sum(len(m.readings) for m in ms if m.kind == "strings") + \
        sum(len(m.readings) for m in ms if m.kind == "joints")


def held_still(twist_sigma: float) -> Robot:
    """The default robot with the twist's process noise ``twist_sigma`` (a mode the model holds still)."""
    d = yaml.safe_load((ROBOTS / "iscr.yaml").read_text())
    for e in d["chain"]:
        if e["type"] == "continuum":
            e["process_sigma"] = [0.7, 0.6, twist_sigma]
        else:
            e["process_sigma"] = 0.02
    return Robot.from_dict(d)


def test_an_indeterminate_marginal_is_one_line_naming_the_state(iscr):
    """gtsam cannot marginalise the information form of a mode held still (process sigma 1e-6); with a
    robust loss there is no covariance-form fallback: one error line naming the state and its time."""
    sim = simulate(iscr, duration=2.0, rate=50.0, seed=0)
    ms = sorted_by_time([Measurement(t, "strings", x) for t, x in sim.strings]
                        + [Measurement(t, "joints", x) for t, x in sim.joints])
    robot = held_still(1e-6)
    plain = Smoother(robot, motion="constant_velocity").smooth(ms)
    assert plain.info["marginals"].startswith("RTS in covariance form")
    with pytest.raises(EstimationError, match=r"marginal covariance of state \d+, t = \d+\.\d{3} s cannot be computed") as err:
        Smoother(robot, motion="constant_velocity", robust="huber").smooth(ms)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
def test_chain_marginals_equal_gtsams(iscr, motion):
    from iscr_fusion.estimation.chain import chain_marginals
    sim = simulate(iscr, duration=3.0, rate=20.0, seed=2)
    ms = sorted_by_time([Measurement(t, "strings", d) for t, d in sim.strings]
                        + [Measurement(t, "joints", d) for t, d in sim.joints])
    sm = Smoother(iscr, motion=motion)
    res = sm.smooth(ms)
    times, attached = sm.attach(ms)
    C = chain_marginals(sm.layout, times, attached, res.means)
    assert max(np.abs(a - b).max() / np.abs(b).max() for a, b in zip(C, res.covs)) < 1e-9


def test_a_mode_held_still_by_a_tiny_process_noise_still_gets_marginals(iscr):
    """Tuning can find a process noise near zero (here the twist's, bounded from above only): gtsam's
    information-form marginals then fail; the covariance-form RTS smoother of the chain does not."""
    robot = held_still(0.005)
    sim = simulate(iscr, duration=20.0, rate=50.0, seed=0)
    ms = sorted_by_time([Measurement(t, "strings", x) for t, x in sim.strings]
                        + [Measurement(t, "joints", x) for t, x in sim.joints])
    res = Smoother(robot, motion="constant_velocity").smooth(ms)
    assert res.info["iterations"].endswith("(converged)")
    assert res.info["marginals"].startswith("RTS in covariance form")
    assert all(np.all(np.linalg.eigvalsh(P) > 0) for P in res.covs)


def test_a_stream_decides_its_conditioning_on_its_first_window(iscr):
    ms = strings_only(iscr, 3.0)
    pulled = []

    def stream():
        for m in ms:
            pulled.append(m)
            yield m
    cond, rest = Smoother(iscr, motion="constant_velocity").stream_conditioning(stream(), 1.0)
    t0 = ms[0].t_ns
    first = [m for m in ms if m.t_ns - t0 <= 1_000_000_000]
    assert len(first) < len(pulled) < len(ms)  # the first window, and the message that closes it
    want = conditioning_directions(StateLayout(iscr, motion="constant_velocity"), first)
    assert cond is not None and np.array_equal(cond.V, want.V) and np.array_equal(cond.sigma, want.sigma)
    assert list(rest) == ms  # every message given back, in order
    pulled.clear()
    cond, rest = Smoother(iscr).stream_conditioning(stream(), 1.0)
    assert cond is None and pulled == []  # the random walk reads nothing ahead
    assert list(rest) == ms


def _along(res, V):
    """Per state: the mean and the standard deviation along each column of ``V``."""
    means = np.array(res.means) @ V
    sd = np.sqrt(np.array([np.diag(V.T @ P @ V) for P in res.covs]))
    return means, sd


def test_windowed_smoothing_uses_the_batch_conditioning(iscr, monkeypatch):
    """With an unobserved mode (strings only, constant velocity) the fixed-lag smoother holds the same
    prior along it as the batch smoother: along the conditioning directions its standard deviations
    are within 0.95..1.2 of the batch ones (measured 0.97..1.17 with a 1 s window) and its means within
    one batch sigma (measured 0.74 sigma at most: ISAM2 relinearises a state only when its step
    exceeds 1e-3, checked every 10 updates, and the readings see this mode only through
    second-order terms).  Without the prior in the window (as before) the standard deviations are
    2.3..14 times the batch ones."""
    ms = strings_only(iscr, 4.0)
    batch = Smoother(iscr, motion="constant_velocity").smooth(ms)
    lag = Smoother(iscr, motion="constant_velocity").smooth_incremental(ms, 1.0)
    assert lag.t_ns == batch.t_ns and lag.info["conditioning"] == batch.info["conditioning"]
    V = conditioning_directions(StateLayout(iscr, motion="constant_velocity"), ms).V
    mb, sb = _along(batch, V)
    ml, sl = _along(lag, V)
    ratio = sl / sb
    assert 0.95 < ratio.min() and ratio.max() < 1.2, (ratio.min(), ratio.max())
    sd = np.sqrt(np.array([np.diag(P) for P in batch.covs]))
    assert np.max(np.abs(np.array(lag.means) - np.array(batch.means)) / sd) < 1.0
    assert np.max(np.abs(ml - mb) / sb) < 1.0
    # the measure is not vacuous: the window without the prior (the old fixed-lag path) is far off
    monkeypatch.setattr(Smoother, "stream_conditioning", lambda self, m, w: (None, iter(m)))
    old = Smoother(iscr, motion="constant_velocity").smooth_incremental(ms, 1.0)
    assert "conditioning" not in old.info
    assert (_along(old, V)[1] / sb).max() > 2.0
