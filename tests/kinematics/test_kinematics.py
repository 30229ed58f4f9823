"""Kinematics core: golden reference, closed forms, Magnus order, Jacobians vs finite differences."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from helpers import central_difference, relative_error
from iscr_fusion.kinematics.basis import chebyshev, constant_curvature_coefficients
from iscr_fusion.kinematics.lie import so3_exp, so3_log
from iscr_fusion.kinematics.routing import PathSpec, Routing
from iscr_fusion.kinematics.segment import Segment

GOLDEN = json.loads((Path(__file__).resolve().parents[1] / "data" / "golden_kinematics.json").read_text())


def golden_segment(order: int, steps: int = 16) -> Segment:
    L = GOLDEN["length"]
    specs = [PathSpec(s["name"], Routing(s["routing"], radius=s["radius"], phase=np.deg2rad(s["phase_deg"]),
                                         turns=s.get("turns", 0.0), segment_length=L),
                      s.get("end", L), 1e-4) for s in GOLDEN["strings"]]
    return Segment("g", L, tuple(GOLDEN["modes"]), strings_spec=specs, magnus_order=order, magnus_steps=steps)


@pytest.mark.parametrize("order,tol", [(4, 1e-6), (6, 2e-10)])
def test_golden_frames_lengths_readings(order, tol):
    seg = golden_segment(order)
    for case in GOLDEN["cases"]:
        c = np.array(case["c"])
        F = seg.frames(c, np.array(case["s"]))
        assert np.abs(F - np.array(case["frames"])).max() < tol
        assert np.allclose(seg.string_lengths(c), case["lengths"], atol=1e-12, rtol=0)
        assert np.allclose(seg.string_readings(c), case["readings"], atol=1e-12, rtol=0)


def test_chebyshev_basis_and_derivative():
    s = np.linspace(0, 0.3, 7)
    x = 2 * s / 0.3 - 1
    T = chebyshev(s, 0.3, 4)
    assert np.allclose(T, np.stack([np.ones_like(x), x, 2 * x**2 - 1, 4 * x**3 - 3 * x], axis=1))
    dT = chebyshev(s, 0.3, 4, derivative=1)
    assert np.allclose(dT, np.stack([0 * x, np.ones_like(x), 4 * x, 12 * x**2 - 3], axis=1) * (2 / 0.3))
    assert chebyshev(s, 0.3, 0).shape == (7, 0)


def plain_segment(strings=(), modes=(3, 3, 1), L=0.25, **kw) -> Segment:
    return Segment("s", L, modes, strings_spec=list(strings), **kw)


@pytest.mark.parametrize("order", [4, 6])
def test_constant_curvature_arc(order):
    L, kappa = 0.25, 4.0
    seg = plain_segment(magnus_order=order)
    c = constant_curvature_coefficients(seg.modes, [0.0, kappa, 0.0])
    s = np.linspace(0, L, 9)
    F = seg.frames(c, s)
    for Fi, si in zip(F, s):
        assert np.allclose(Fi[:3, :3], so3_exp([0, kappa * si, 0]), atol=1e-12)
        assert np.allclose(Fi[:3, 3], [(1 - np.cos(kappa * si)) / kappa, 0, np.sin(kappa * si) / kappa], atol=1e-12)
    # a general direction and torsion-free arc about an in-plane axis
    k = np.array([2.0, -3.0, 0.0])
    T = seg.tip(constant_curvature_coefficients(seg.modes, k))
    assert np.allclose(T[:3, :3], so3_exp(k * L), atol=1e-12)


def test_parallel_routing_closed_form(rng):
    L = 0.25
    specs = [PathSpec(f"p{i}", Routing("parallel", radius=0.01, phase=ph, segment_length=L), end, 1e-4)
             for i, (ph, end) in enumerate([(0.3, L), (2.0, L), (4.0, 0.1), (5.5, 0.17)])]
    seg = plain_segment(specs)
    for _ in range(5):
        kx, ky = rng.uniform(-8, 8, 2)
        c = constant_curvature_coefficients(seg.modes, [kx, ky, 0.0])
        expect = [p.end * (1 + kx * p.routing.radius * np.sin(p.routing.phase)
                           - ky * p.routing.radius * np.cos(p.routing.phase)) for p in specs]
        assert np.allclose(seg.string_lengths(c), expect, atol=1e-14)
        assert np.allclose(seg.string_readings(c), np.array(expect) - [p.end for p in specs], atol=1e-14)


def test_straight_helix_and_mid_segment_end():
    L = 0.25
    for turns, end in [(1.0, L), (-2.5, L), (0.75, 0.11)]:
        spec = PathSpec("h", Routing("helical", radius=0.012, phase=0.4, turns=turns, segment_length=L), end, 1e-4)
        seg = plain_segment([spec])
        expect = end * np.sqrt(1 + (0.012 * 2 * np.pi * turns / L) ** 2)
        assert np.isclose(seg.string_lengths(np.zeros(seg.n_coeffs))[0], expect, rtol=0, atol=1e-14)
        assert seg.string_readings(np.zeros(seg.n_coeffs))[0] == 0.0


def test_string_terminating_mid_segment_ignores_curvature_beyond_its_end():
    L = 0.25
    spec = PathSpec("m", Routing("parallel", radius=0.01, phase=np.pi / 2, segment_length=L), 0.1, 1e-4)
    seg = Segment("s", L, (4, 0, 0), strings_spec=[spec])
    J = seg.string_jacobian(np.zeros(4))
    # curvature u_x = T_k(x); the string sees only s in [0, 0.1]: dl/dc_k = r_y int_0^0.1 T_k ds
    s = np.linspace(0, 0.1, 20001)
    expect = [0.01 * np.trapezoid(chebyshev(s, L, 4)[:, k], s) for k in range(4)]
    assert np.allclose(J[0], expect, atol=1e-11)


def test_table_routing_matches_equivalent_helix():
    L = 0.25
    s = np.linspace(0, L, 61)
    phi = 0.2 + 2 * np.pi * 0.5 * s / L
    tab = Routing("table", segment_length=L, table_s=tuple(s), table_rx=tuple(0.01 * np.cos(phi)),
                  table_ry=tuple(0.01 * np.sin(phi)))
    hel = Routing("helical", radius=0.01, phase=0.2, turns=0.5, segment_length=L)
    seg = plain_segment([PathSpec("t", tab, L, 1e-4), PathSpec("h", hel, L, 1e-4)])
    c = np.array([3.0, -1.0, 0.5, 2.0, 1.0, -0.5, 1.5])
    lt, lh = seg.string_lengths(c)
    assert abs(lt - lh) < 1e-7


def magnus_error(order: int, steps: int, c: np.ndarray) -> float:
    seg = Segment("v", 0.3, (3, 3, 2), magnus_order=order, magnus_steps=steps)
    ref = Segment("v", 0.3, (3, 3, 2), magnus_order=6, magnus_steps=1024).frames(c, [0.3])[0]
    return float(np.abs(seg.frames(c, [0.3])[0] - ref).max())


@pytest.mark.parametrize("order,steps", [(4, [4, 8, 16, 32]), (6, [2, 4, 8, 16])])
def test_magnus_convergence_order(order, steps):
    c = np.array([6.0, 4.0, -3.0, -5.0, 3.0, 2.0, 2.0, -1.5])
    err = [magnus_error(order, n, c) for n in steps]
    slope = -np.polyfit(np.log(steps), np.log(err), 1)[0]
    assert abs(slope - order) < 0.6, (order, err, slope)


def fd_body_jacobian(seg: Segment, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Body-twist Jacobian by central differences of ``log(T(c)^-1 T(c + d))``."""
    from iscr_fusion.kinematics.lie import se3_inv, se3_log
    Finv = se3_inv(seg.frames(c, s))
    return central_difference(lambda cc: se3_log(Finv @ seg.frames(cc, s)), c)


@pytest.mark.parametrize("order", [4, 6])
@pytest.mark.parametrize("zero", [True, False])
def test_pose_jacobian_vs_finite_differences(order, zero, rng):
    seg = plain_segment(modes=(3, 2, 2), magnus_order=order)
    c = np.zeros(seg.n_coeffs) if zero else rng.normal(scale=4.0, size=seg.n_coeffs)
    s = np.array([0.0, 0.03, 0.11, 0.2, 0.25])
    F, J = seg.frames_and_jacobians(c, s)
    assert np.isfinite(J).all() and np.isfinite(F).all()
    assert np.allclose(F, seg.frames(c, s))
    Jn = fd_body_jacobian(seg, c, s)
    assert relative_error(J, Jn) < 1e-6
    assert np.abs(J[0]).max() == 0.0  # the base frame does not move


@pytest.mark.parametrize("zero", [True, False])
def test_reading_jacobian_vs_finite_differences(single, zero, rng):
    seg = single.segment("seg1")
    for paths in (seg.strings, seg.tendons):
        c = np.zeros(seg.n_coeffs) if zero else rng.normal(scale=5.0, size=seg.n_coeffs)
        z, J = paths.readings_and_jacobian(c)
        assert np.isfinite(J).all()
        assert np.allclose(z, paths.readings(c))
        assert relative_error(J, central_difference(paths.readings, c)) < 1e-6


def fd_tip_jacobian(robot, x):
    """``[dp/dx; dtheta/dx]`` by central differences, ``dtheta = log(R(x + d) R(x)^T)``."""
    R0t = robot.tip(x)[:3, :3].T

    def pose(xx):
        T = robot.tip(xx)
        return np.concatenate([T[:3, 3], so3_log(T[:3, :3] @ R0t)])
    return central_difference(pose, x)


@pytest.mark.parametrize("zero", [True, False])
def test_tip_and_backbone_jacobians_vs_finite_differences(iscr, zero, rng):
    x = iscr.zero_state() if zero else rng.normal(scale=0.6, size=iscr.state_size) * np.where(
        np.arange(iscr.state_size) < 3, 1.0, 6.0)
    T, J = iscr.tip_and_jacobian(x)
    assert np.isfinite(J).all()
    assert np.allclose(T, iscr.tip(x))
    assert relative_error(J, fd_tip_jacobian(iscr, x)) < 1e-6
    F, Jp = iscr.backbone_and_jacobians(x, 11)
    assert F.shape == (22, 4, 4) and Jp.shape == (22, 3, iscr.state_size)
    assert np.allclose(F[-1], T)
    Jn = central_difference(lambda xx: iscr.backbone(xx, 11)[:, :3, 3], x)
    assert relative_error(Jp, Jn) < 1e-6


def test_straight_robot_geometry(iscr):
    x = iscr.zero_state()
    T = iscr.tip(x)
    # straight: heights add up: joint origins 0.10 + 0.15 + 0.30, seg origins 0.05 + 0.01, lengths 0.25 + 0.20
    assert np.allclose(T[:3, 3], [0, 0, 0.10 + 0.15 + 0.30 + 0.05 + 0.25 + 0.01 + 0.20])
    assert np.allclose(T[:3, :3], np.eye(3))
    bb = iscr.backbone(x, 21)
    assert bb.shape == (42, 4, 4)
    assert np.all(np.diff(bb[:, 2, 3]) >= 0)
