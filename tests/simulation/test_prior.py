"""The mechanics prior (issue 21): loads anywhere on the Cosserat rod, the learnt prior, the
``prior:`` section, the mean-reverting process, and the estimators on Cosserat truth under loads."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from iscr_fusion.errors import RobotDescriptionError
from iscr_fusion.estimation.models import StateLayout
from iscr_fusion.estimation.propagate import tip_with_covariance
from iscr_fusion.io.descriptions import write_prior
from iscr_fusion.kinematics.robot import Robot
from iscr_fusion.simulation.cosserat import CosseratRobot
from iscr_fusion.simulation.loads import LoadedRod, Loads
from iscr_fusion.simulation.prior import Envelope, PriorError, learn_prior

ROBOTS = Path(__file__).resolve().parents[2] / "datasets" / "robots"
SINGLE = ROBOTS / "single_segment.yaml"


@pytest.fixture(scope="module")
def single() -> Robot:
    return Robot.from_yaml(SINGLE)


def test_tip_loads_and_tensions_agree_with_the_tip_shooting(single: Robot) -> None:
    rng = np.random.default_rng(3)
    B = 4
    loads = Loads.zeros(single, B)
    loads.tip_force = rng.normal(size=(B, 3)) * 0.3
    loads.tip_moment = rng.normal(size=(B, 3)) * 0.02
    loads.tensions = rng.uniform(0, 3, size=(B, len(single.tendon_names)))
    sol = LoadedRod(single, steps=40, coarse_steps=10).solve(loads)
    ref = CosseratRobot(single, steps=40).solve(loads.joints, loads.tensions, loads.tip_force, loads.tip_moment)
    assert sol.converged.all() and ref.converged.all()
    assert np.abs(sol.tip - ref.tip).max() < 1e-7


def test_small_point_and_distributed_loads_bend_as_a_cantilever(single: Robot) -> None:
    """Euler–Bernoulli: a force F at s = a deflects the tip by F a^2 (3 L - a) / (6 EI); a uniform
    load w by w L^4 / (8 EI) (small loads: linear within 0.5%)."""
    EI, L = 0.02, 0.25
    loads = Loads.zeros(single, 2, 1)
    F, w = 1e-3, 1e-3
    loads.point_force[0, 0] = [F, 0.0, 0.0]
    loads.point_s[0, 0] = 0.5 * L
    loads.distributed[1, 0] = [0.0, w, 0.0]
    sol = LoadedRod(single).solve(loads)
    assert sol.converged.all()
    a = 0.5 * L
    assert sol.tip[0, 0, 3] == pytest.approx(F * a**2 * (3 * L - a) / (6 * EI), rel=5e-3)
    assert sol.tip[1, 1, 3] == pytest.approx(w * L**4 / (8 * EI), rel=5e-3)


def test_envelope_rejects_bad_keys() -> None:
    with pytest.raises(PriorError, match=r"loads\.bogus: unknown key"):
        Envelope.from_mapping({"bogus": 1})
    with pytest.raises(PriorError, match="deflection"):
        Envelope.from_mapping({"deflection": 2.0})
    with pytest.raises(PriorError, match="every load kind has weight 0"):
        Envelope.from_mapping({k: 0 for k in ("tip_force", "tip_moment", "distributed", "point_forces",
                                              "point_moments", "tendons")})
    assert Envelope.from_mapping({"deflection": 0.25, "max_points": 0}).deflection == 0.25


@pytest.fixture(scope="module")
def small_prior(single: Robot) -> object:
    return learn_prior(single, Envelope(deflection=0.3), samples=12, seed=5, modes=[(4, 4, 2)])


@pytest.mark.slow
def test_prior_is_positive_definite_and_the_same_for_the_same_seed(single: Robot, small_prior: object) -> None:
    again = learn_prior(single, Envelope(deflection=0.3), samples=12, seed=5, modes=[(4, 4, 2)], jobs=2)
    assert np.array_equal(small_prior.cov, again.cov)  # type: ignore[attr-defined]
    assert np.array_equal(small_prior.mean, again.mean)  # type: ignore[attr-defined]
    assert np.linalg.eigvalsh(small_prior.cov).min() > 0  # type: ignore[attr-defined]
    other = learn_prior(single, Envelope(deflection=0.3), samples=12, seed=6, modes=[(4, 4, 2)])
    assert not np.array_equal(small_prior.cov, other.cov)  # type: ignore[attr-defined]


def _with_prior(tmp_path: Path, prior: object) -> Path:
    out = tmp_path / "r_prior.yaml"
    write_prior(SINGLE, out, prior.to_section())  # type: ignore[attr-defined]
    return out


def test_prior_section_round_trip_keeps_every_other_line(tmp_path: Path, small_prior: object) -> None:
    out = _with_prior(tmp_path, small_prior)
    src = SINGLE.read_text().splitlines()
    got = out.read_text().splitlines()
    changed = [a for a in src if a not in got]
    assert changed == ["    modes: [3, 3, 1]"]
    assert "    modes: [4, 4, 2]" in got and "prior:" in got
    r = Robot.from_yaml(out)
    assert r.shape_prior is not None
    assert np.allclose(r.shape_prior.cov, small_prior.cov, rtol=1e-5, atol=1e-9)  # type: ignore[attr-defined]
    with pytest.raises(Exception, match="exists already"):
        write_prior(SINGLE, out, small_prior.to_section())  # type: ignore[attr-defined]
    text = out.read_text().replace("    modes: [4, 4, 2]", "    modes: [3, 3, 1]")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(RobotDescriptionError, match=r"prior\.modes\.seg1: the prior was learnt with modes"):
        Robot.from_yaml(bad)


def test_mean_reverting_process_keeps_the_prior_stationary(tmp_path: Path, small_prior: object) -> None:
    r = Robot.from_yaml(_with_prior(tmp_path, small_prior))
    lay = StateLayout(r)
    x0, P = lay.prior()
    assert np.all(x0 == 0)
    cols = r.shape_prior.cols  # type: ignore[union-attr]
    assert np.allclose(P[np.ix_(cols, cols)], r.shape_prior.second_moment)  # type: ignore[union-attr]
    for dt in (1e-3, 0.02, 1.0, 100.0):
        F, Q = lay.process(dt)
        assert np.allclose(F @ P @ F.T + Q, P, atol=1e-10 * np.abs(P).max())
        assert np.linalg.eigvalsh(Q[np.ix_(cols, cols)]).min() > 0
    # short steps: the random walk's diffusion diag(process_sigma^2) dt
    F, Q = lay.process(1e-8)
    assert np.allclose(Q[np.ix_(cols, cols)] / 1e-8, np.diag(r.process_sigma[cols] ** 2), rtol=1e-3, atol=1e-3)
    # without a prior nothing changes: the random walk
    F0, _ = StateLayout(Robot.from_yaml(SINGLE)).process(0.5)
    assert np.array_equal(F0, np.eye(len(F0)))


def test_tip_covariance_carries_the_discrepancy(tmp_path: Path, small_prior: object) -> None:
    r = Robot.from_yaml(_with_prior(tmp_path, small_prior))
    q = r.zero_state()
    _, C = tip_with_covariance(r, q, np.zeros((r.state_size, r.state_size)))
    assert np.allclose(C, small_prior.tip_discrepancy, rtol=1e-5)  # type: ignore[attr-defined]
    s = r.segments[0].strings.sigmas
    base = Robot.from_yaml(SINGLE).segments[0].strings.sigmas
    assert np.all(s >= base) and np.any(s > base)


@pytest.mark.slow
def test_cli_prior_writes_a_loadable_description(tmp_path: Path) -> None:
    out = tmp_path / "p.yaml"
    loads = tmp_path / "loads.yaml"
    loads.write_text("deflection: 0.2\nmax_points: 1\n")
    p = subprocess.run([sys.executable, "-m", "iscr_fusion", "prior", "--robot", str(SINGLE), "--out", str(out),
                        "--samples", "10", "--modes", "3,3,2", "--loads", str(loads)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert "Monte-Carlo error" in p.stdout and Robot.from_yaml(out).shape_prior is not None


def test_cli_prior_refuses_bad_input_before_any_work(tmp_path: Path) -> None:
    out = tmp_path / "p.yaml"
    out.write_text("earlier\n")
    loads = tmp_path / "loads.yaml"
    loads.write_text("deflection: 0.2\n")
    cmd = [sys.executable, "-m", "iscr_fusion", "prior", "--robot", str(SINGLE), "--out", str(out), "--samples", "10",
           "--loads", str(loads)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "exists already" in p.stderr and "Traceback" not in p.stderr
    loads.write_text("deflection: -1\n")
    p = subprocess.run(cmd + ["--force"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "deflection" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run(cmd[:-2] + ["--modes", "3,3", "--force"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "--modes" in p.stderr and "Traceback" not in p.stderr
    assert out.read_text() == "earlier\n"


def test_backbone_covariance_carries_the_discrepancy(tmp_path: Path, small_prior: object) -> None:
    from iscr_fusion.estimation.propagate import backbone_with_covariance, backbone_with_covariance_unscented
    r = Robot.from_yaml(_with_prior(tmp_path, small_prior))
    q = r.zero_state()
    Z = np.zeros((r.state_size, r.state_size))
    d = small_prior.backbone_discrepancy[0]  # type: ignore[attr-defined]
    for f in (backbone_with_covariance, backbone_with_covariance_unscented):
        _, C = f(r, q, Z, len(d))
        assert np.allclose(C, d, rtol=1e-5, atol=1e-15)
    _, C = backbone_with_covariance(r, q, Z, 2)  # the two ends
    assert np.allclose(C, d[[0, -1]], rtol=1e-5, atol=1e-15)
    assert np.all(Robot.from_yaml(SINGLE).backbone_discrepancy(5) == 0)


def test_tuned_string_sigma_is_written_without_the_discrepancy(tmp_path: Path, small_prior: object) -> None:
    """``tune`` scales the effective sigma (own and discrepancy in quadrature); what it writes is the
    own part, so that loading the description adds the discrepancy once."""
    from iscr_fusion.estimation.tuning.edits import noise_edits
    from iscr_fusion.estimation.tuning.parameters import NoiseParameter
    r = Robot.from_yaml(_with_prior(tmp_path, small_prior))
    seg = r.segments[0]
    p = NoiseParameter("seg1 strings sigma", "sensors", "seg1", -1, np.zeros(0, dtype=np.int64), 0,
                       seg.strings.sigmas.copy(), "m", "sigma", tuple(seg.strings.names))
    assert noise_edits(r, [(p, 1.0)], "random_walk") == []
    edits = noise_edits(r, [(p, 2.0)], "random_walk")
    d = r.description["prior"]["discrepancy"]["strings"]
    for e, eff in zip(edits, seg.strings.sigmas):
        assert e.value == pytest.approx(np.sqrt((2 * eff) ** 2 - d[e.name] ** 2), rel=1e-9)


def test_every_estimator_starts_from_the_prior(tmp_path: Path, small_prior: object) -> None:
    """The EKF (every online transport feeds an OnlineSession over it), the smoother's prior factor
    and the static solve take the prior's covariance."""
    from iscr_fusion.estimation.factor_rows import prior_matrices
    from iscr_fusion.estimation.online import OnlineSession
    from iscr_fusion.estimation.static import solve_shape
    r = Robot.from_yaml(_with_prior(tmp_path, small_prior))
    sp = r.shape_prior
    assert sp is not None
    ix = np.ix_(sp.cols, sp.cols)
    assert np.allclose(OnlineSession(r).tracker.ekf.P[ix], sp.second_moment)
    _, R0 = prior_matrices(StateLayout(r))
    assert np.allclose(np.linalg.inv(R0.T @ R0)[ix], sp.second_moment, rtol=1e-8, atol=1e-12)
    # the static solve with no readings returns the prior
    sol = solve_shape(r, {})
    assert np.allclose(sol.cov[ix], sp.second_moment, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("change,match", [
    (lambda p: p.update(mean=p["mean"][:-1]), r"prior\.mean: must be a list of"),
    (lambda p: p["covariance"][0].__setitem__(0, -1.0), r"prior\.covariance: must be symmetric positive definite"),
    (lambda p: p["covariance"][0].__setitem__(1, 1e300), r"prior\.covariance: must be a"),
    (lambda p: p["discrepancy"]["strings"].update({"nobody": 1e-4}), r"prior\.discrepancy\.strings"),
    (lambda p: p["discrepancy"].update(tip=[[1.0]]), r"prior\.discrepancy\.tip: must be a 6 x 6"),
    (lambda p: p.update(bogus=1), r"prior\.bogus: unknown key"),
])
def test_a_bad_prior_section_is_one_clear_error(small_prior: object, change: object, match: str) -> None:
    import copy
    d = copy.deepcopy(Robot.from_yaml(SINGLE).description)
    sec = copy.deepcopy(small_prior.to_section())  # type: ignore[attr-defined]
    for e in d["chain"]:
        if e["type"] == "continuum":
            e["modes"] = list(sec["modes"][e["name"]])
    change(sec)  # type: ignore[operator]
    d["prior"] = sec
    with pytest.raises(RobotDescriptionError, match=match):
        Robot.from_dict(d)
