"""Measurement and process models: H against central differences, tendon bias rows, process noise."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import central_difference as fd
from helpers import relative_error
from iscr_fusion.estimation.models import EncoderModel, SensorSuite, StateLayout, StringModel, TendonModel


def random_state(layout, rng):
    x = rng.normal(scale=3.0, size=layout.size)
    x[: len(layout.robot.joints)] = rng.uniform(-0.5, 0.5, len(layout.robot.joints))
    for i in list(layout.bias_index.values()) + list(layout.strain_index.values()):
        x[i] = rng.normal(scale=1e-3)
    return x


@pytest.mark.parametrize("motion", ["random_walk", "constant_velocity"])
@pytest.mark.parametrize("zero", [True, False])
def test_every_H_matches_central_differences(iscr, single, motion, zero, rng):
    for robot in (iscr, single):
        layout = StateLayout(robot, motion=motion, tendon_bias=True)
        suite = SensorSuite(layout)
        x = np.zeros(layout.size) if zero else random_state(layout, rng)
        for m in suite.models:
            e = m.evaluate(x)
            assert np.isfinite(e.H).all()
            Hn = fd(lambda v: m.evaluate(v).h, x)
            assert relative_error(e.H, Hn) < 1e-6, (m.kind, robot.name)


def test_subsets_and_order(iscr, rng):
    layout = StateLayout(iscr)
    m = StringModel(layout, iscr.segment("seg2"))
    x = random_state(layout, rng)
    full = m.evaluate(x)
    sub = m.evaluate(x, ["seg2/s3", "seg2/s1"])
    assert sub.names == ["seg2/s3", "seg2/s1"]
    assert np.allclose(sub.h, full.h[[2, 0]]) and np.allclose(sub.H, full.H[[2, 0]])
    assert np.all(full.H[:, iscr.slices["seg1"]] == 0) and np.all(full.H[:, :3] == 0)
    with pytest.raises(KeyError):
        m.evaluate(x, ["seg1/s1"])
    z, ev = SensorSuite(layout).evaluate(x, {"seg1/s2": 0.001, "j2": 0.1, "nobody": 1.0})
    assert ev.names == ["seg1/s2", "j2"] and z.tolist() == [0.001, 0.1]


def test_tendon_bias_enters_its_own_rows(single, rng):
    layout = StateLayout(single, tendon_bias=True)
    assert list(layout.bias_index) == ["seg1/t1", "seg1/t2", "seg1/t3", "seg1/t4"]
    assert layout.size == 7 + 4 and layout.names[-1] == "seg1/t4/bias"
    m = TendonModel(layout, single.segment("seg1"))
    x = random_state(layout, rng)
    e = m.evaluate(x, ["seg1/t3", "seg1/t1"])
    b = [layout.bias_index["seg1/t3"], layout.bias_index["seg1/t1"]]
    assert e.H[0, b[0]] == 1.0 and e.H[1, b[1]] == 1.0
    assert e.H[0, b[1]] == 0.0 and e.H[1, b[0]] == 0.0
    x0 = x.copy(); x0[7:] = 0.0
    assert np.allclose(e.h - m.evaluate(x0, ["seg1/t3", "seg1/t1"]).h, x[b])
    # without bias in the state, no bias columns
    assert StateLayout(single).size == 7
    assert np.allclose(StringModel(layout, single.segment("seg1")).evaluate(x).H[:, 7:], 0.0)


def test_encoder_model(iscr):
    layout = StateLayout(iscr)
    m = EncoderModel(layout)
    x = np.arange(layout.size, dtype=float)
    e = m.evaluate(x, ["j3", "j1"])
    assert e.h.tolist() == [2.0, 0.0] and e.H[0, 2] == 1 and e.H[1, 0] == 1 and e.H.sum() == 2
    assert np.allclose(e.sigma, 5e-4)


def test_process_models(iscr):
    dt = 0.02
    rw = StateLayout(iscr)
    F, Q = rw.process(dt)
    n = iscr.state_size
    assert np.allclose(F, np.eye(rw.size))
    assert np.allclose(np.diag(Q)[:n], iscr.process_sigma**2 * dt)
    strain = [iscr.segment(s).axial_strain_process_sigma ** 2 * dt for s in rw.strain_index]
    assert list(rw.strain_index) == ["seg1", "seg2"] and np.allclose(np.diag(Q)[n:], strain)
    cv = StateLayout(iscr, motion="constant_velocity")
    F, Q = cv.process(dt)
    assert cv.size == 2 * n + 2 and np.allclose(np.diag(Q)[2 * n:], strain)
    assert StateLayout(iscr, axial_strain=False).size == n
    assert np.allclose(F[:n, n:2 * n], dt * np.eye(n))
    s2 = iscr.process_sigma**2
    assert np.allclose(np.diag(Q)[:n], s2 * dt**3 / 3) and np.allclose(np.diag(Q)[n:2 * n], s2 * dt)
    assert np.allclose(Q[:n, n:2 * n], np.diag(s2 * dt**2 / 2))
    assert np.all(np.linalg.eigvalsh(Q) > 0)
    mu, P = cv.prior()
    assert np.allclose(mu, 0) and np.allclose(np.diag(P)[:n], iscr.prior_sigma**2)
    assert np.allclose(np.diag(P)[2 * n:], [iscr.segment(s).axial_strain_sigma ** 2 for s in cv.strain_index])
    with pytest.raises(ValueError):
        StateLayout(iscr, motion="jerk")
