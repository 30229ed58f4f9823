"""Quasi-static Cosserat-rod ground truth for the simulator (not the modal model).

Each segment is a Cosserat rod with shear and extension (Antman; Rucker & Webster 2011):
``p' = R v``, ``R' = R hat(u)``, with the linear constitutive law
``m_b = K_bt u`` (``K_bt = diag(EI, EI, GJ)``) and ``n_b = K_se (v - e3)``
(``K_se = diag(GA, GA, EA)``), stress-free straight.

Loads are an external tip force ``F`` and moment ``M`` (base frame) and the tensions ``tau_i``
of the actuation tendons, each routed on the segment's own path ``r_i(s)`` and terminating at
its ``end``.  Tendons of more distal segments run through a proximal segment in a central
sheath (at the backbone: they compress it, with no moment).  Cutting the robot at ``s`` and
balancing the free body from ``s`` to the tip (which includes the tendon pieces) gives, with
``t_i`` the unit tangent of tendon ``i`` and ``P`` the tip position::

    n(s) = F - sum_i tau_i t_i(s)
    m(s) = M + (P - p(s)) x F - sum_i (R r_i) x tau_i t_i(s)

with ``t_i = R (v + u x r_i + r_i') / |v + u x r_i + r_i'|`` (an implicit equation in ``u, v``
solved by fixed-point iteration; the contraction factor is about ``tau r^2 / EI``).  The unknown
tip position ``P`` makes this a boundary-value problem, solved by Newton shooting on ``P``
(finite-difference Jacobian, an inner RK4 in ``s``), vectorised over all time samples.
:func:`solve_bvp_reference` solves the same boundary-value problem with
``scipy.integrate.solve_bvp`` (collocation, ``P`` as a free parameter); the tests check that both
agree to 1e-8 m.

Revolute joints are rigid: they transmit every load.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from .._typing import Array
from ..kinematics.lie import cross, hat
from ..kinematics.robot import Revolute, Robot
from ..kinematics.segment import Segment

DEFAULT_EI = 0.02
"""Bending stiffness [N m^2] when the description gives none."""
DEFAULT_GJ_RATIO = 0.75
"""Torsional stiffness ``GJ = 0.75 EI`` when the description gives none."""
DEFAULT_EA = 1.0e4
"""Axial stiffness [N] when the description gives none (nearly inextensible)."""
DEFAULT_GA = 5.0e3
"""Shear stiffness [N] when the description gives neither GA nor EA."""
STRAIN_FIXED_POINT_ITERATIONS = 3
"""Fixed-point iterations of the implicit strain equations at each RK4 stage."""
SHOOTING_TOL = 1e-11
"""Tip-position residual [m] of the Newton shooting."""
SHOOTING_MAX_ITERATIONS = 40
"""Newton iterations of the shooting (coarse and fine rod each)."""
SHOOTING_FD_STEP = 1e-7
"""Finite-difference step [m] of the coarse shooting Jacobian."""
SHOOTING_MAX_STEP = 0.05
"""Largest Newton step of the tip position [m]."""
SOLVE_BATCH = 512
"""Static problems solved together in one vectorised shooting."""


def stiffness(seg: Segment) -> tuple[Array, Array]:
    """``(K_bt, K_se)`` diagonals of a segment: ``[EI, EI, GJ]`` [N m^2] and ``[GA, GA, EA]`` [N]."""
    st = seg.stiffness
    EI = st.get("EI", DEFAULT_EI)
    GJ = st.get("GJ", DEFAULT_GJ_RATIO * EI)
    EA = st.get("EA", DEFAULT_EA)
    GA = st.get("GA", st.get("EA", DEFAULT_GA) / 2.0 if "EA" in st else DEFAULT_GA)
    return np.array([EI, EI, GJ]), np.array([GA, GA, EA])


@dataclass
class RodSolution:
    """Truth at ``N`` samples: per segment, nodes ``s`` (K,), frames (N, K, 4, 4), strains ``u, v`` (N, K, 3)."""

    s: list[Array]
    frames: list[Array]
    u: list[Array]
    v: list[Array]
    tip: Array  # (N, 4, 4)
    converged: Array  # (N,) bool


class _SegmentRod:
    """Precomputed tendon offsets of one segment at the RK4 stage points."""

    def __init__(self, seg: Segment, steps: int, own_tendons: list[str], distal: list[str]) -> None:
        self.seg = seg
        self.steps = steps
        self.h = seg.length / steps
        self.s_nodes = np.linspace(0.0, seg.length, steps + 1)
        self.Kbt, self.Kse = stiffness(seg)
        self.paths = [p for p in seg.tendons.paths]
        self.own = own_tendons
        self.distal = distal
        # r, r' at nodes and midpoints (RK4 stages use s_k, s_k + h/2, s_k + h)
        half = np.linspace(0.0, seg.length, 2 * steps + 1)
        self.s_half = half
        m = len(self.paths)
        self.r = np.zeros((m, half.size, 3))
        self.dr = np.zeros((m, half.size, 3))
        self.active = np.zeros((m, half.size), dtype=bool)
        for i, p in enumerate(self.paths):
            self.r[i], self.dr[i] = p.routing.offsets(half)
            self.active[i] = half <= p.end + 1e-12

    def strains(self, R: Array, p: Array, k2: int, F: Array, M: Array, P: Array,
                tau_own: Array, tau_distal: Array) -> tuple[Array, Array]:
        """Body strains ``u, v`` (B, 3) at half-grid index ``k2`` for states ``R`` (B,3,3), ``p`` (B,3)."""
        return self.strains_at(R, p, self.r[None, :, k2], self.dr[None, :, k2], self.active[None, :, k2],
                               F, M, P, tau_own, tau_distal)

    def strains_at(self, R: Array, p: Array, r: Array, dr: Array, active: Array, F: Array, M: Array, P: Array,
                   tau_own: Array, tau_distal: Array) -> tuple[Array, Array]:
        """Body strains from the cut balance (module docstring) for tendon offsets ``r, r'`` of shape
        (B or 1, m, 3) and ``active`` (B or 1, m): the fixed-point solve of the implicit equations."""
        Rt = np.swapaxes(R, -1, -2)
        Fb = np.einsum("bij,bj->bi", Rt, F)
        Mb = np.einsum("bij,bj->bi", Rt, M + cross(P - p, F))
        tau = tau_own * active  # (B, m)
        tau_c = tau_distal.sum(axis=1) if tau_distal.size else np.zeros(len(R))
        e3 = np.array([0.0, 0.0, 1.0])
        u = Mb / self.Kbt
        v = e3 + Fb / self.Kse
        for _ in range(STRAIN_FIXED_POINT_ITERATIONS):
            w = v[:, None, :] + cross(u[:, None, :], r) + dr  # (B, m, 3)
            t = w / np.linalg.norm(w, axis=-1, keepdims=True)
            tc = v / np.linalg.norm(v, axis=-1, keepdims=True)
            nb = Fb - np.einsum("bm,bmi->bi", tau, t) - tau_c[:, None] * tc
            mb = Mb - np.einsum("bm,bmi->bi", tau, cross(np.broadcast_to(r, t.shape), t))
            u = mb / self.Kbt
            v = e3 + nb / self.Kse
        return u, v

    def integrate(self, R0: Array, p0: Array, F: Array, M: Array, P: Array, tau_own: Array,
                  tau_distal: Array, keep: bool) -> tuple[Array, Array, list[tuple[Array, Array, Array, Array]]]:
        """RK4 from the segment base; returns the end ``(R, p)`` and, if ``keep``, node data."""
        R, p = R0.copy(), p0.copy()
        nodes = []

        def deriv(Rs: Array, ps: Array, k2: int) -> tuple[Array, Array, Array, Array]:
            u, v = self.strains(Rs, ps, k2, F, M, P, tau_own, tau_distal)
            dR = Rs @ hat(u)
            dp = np.einsum("bij,bj->bi", Rs, v)
            return dR, dp, u, v

        h = self.h
        for k in range(self.steps):
            k2 = 2 * k
            dR1, dp1, u1, v1 = deriv(R, p, k2)
            if keep:
                nodes.append((R.copy(), p.copy(), u1, v1))
            dR2, dp2, _, _ = deriv(R + 0.5 * h * dR1, p + 0.5 * h * dp1, k2 + 1)
            dR3, dp3, _, _ = deriv(R + 0.5 * h * dR2, p + 0.5 * h * dp2, k2 + 1)
            dR4, dp4, _, _ = deriv(R + h * dR3, p + h * dp3, k2 + 2)
            R = R + h / 6.0 * (dR1 + 2 * dR2 + 2 * dR3 + dR4)
            p = p + h / 6.0 * (dp1 + 2 * dp2 + 2 * dp3 + dp4)
        # re-orthonormalise (RK4 drift is ~1e-12; keep frames exactly rotations)
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt
        if keep:
            _, _, u, v = deriv(R, p, 2 * self.steps)
            nodes.append((R.copy(), p.copy(), u, v))
        return R, p, nodes


class CosseratRobot:
    """Quasi-static Cosserat model of a whole robot (see the module docstring).

    Parameters
    ----------
    robot : the description (geometry, tendon routing, ``stiffness``).
    steps : RK4 steps per segment (a multiple of 50 keeps 51 evenly spaced truth frames on nodes).
    coarse_steps : RK4 steps of the coarse rod whose Newton solve (with a finite-difference
        Jacobian) seeds the fine one; the fine iterations reuse the coarse Jacobian.
    """

    def __init__(self, robot: Robot, steps: int = 100, coarse_steps: int = 10) -> None:
        self.robot = robot
        self.steps = steps
        self.tendon_names = [p.name for s in robot.segments for p in s.tendons.paths]
        self._index = {n: i for i, n in enumerate(self.tendon_names)}
        self.rods = self._rods(steps)
        self.coarse = self._rods(coarse_steps)

    def _rods(self, steps: int) -> list[_SegmentRod]:
        segs = self.robot.segments
        return [_SegmentRod(seg, steps, [p.name for p in seg.tendons.paths],
                            [p.name for s in segs[i + 1:] for p in s.tendons.paths]) for i, seg in enumerate(segs)]

    def _shoot(self, rods: list[_SegmentRod], joints: Array, tau: Array, F: Array, M: Array, P: Array,
               keep: bool) -> tuple[Array, list[list[tuple[Array, Array, Array, Array]]]]:
        """Integrate base to tip for tip-position guesses ``P``; end frames (B, 4, 4) and node data."""
        B = len(P)
        W = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
        out = []
        ji = si = 0
        for e in self.robot.elements:
            if isinstance(e, Revolute):
                th = joints[:, ji]
                ji += 1
                L = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
                L[:, :3, :3] += np.sin(th)[:, None, None] * e._K + (1 - np.cos(th))[:, None, None] * e._K2
                W = W @ e.origin @ L
                continue
            rod = rods[si]
            si += 1
            W = W @ e.origin
            own = tau[:, [self._index[n] for n in rod.own]] if rod.own else np.zeros((B, 0))
            dist = tau[:, [self._index[n] for n in rod.distal]] if rod.distal else np.zeros((B, 0))
            R, p, nodes = rod.integrate(W[:, :3, :3], W[:, :3, 3], F, M, P, own, dist, keep)
            W = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
            W[:, :3, :3], W[:, :3, 3] = R, p
            out.append(nodes)
        return W, out

    def _newton(self, rods: list[_SegmentRod], args: tuple[Array, ...], P: Array, J: Array | None,
                tol: float, max_iterations: int) -> tuple[Array, Array, Array]:
        """Newton on ``g(P) = p_end(P) - P``; with ``J`` given it is reused (a chord method)."""
        B = len(P)
        eps = SHOOTING_FD_STEP
        joints, tau, F, M = args
        for _ in range(max_iterations):
            if J is None:
                PP = np.concatenate([P] + [P + eps * np.eye(3)[k] for k in range(3)])
                j4, tau4, F4, M4 = (np.concatenate([x] * 4) for x in args)
                W, _ = self._shoot(rods, j4, tau4, F4, M4, PP, False)
                g_all = W[:, :3, 3] - PP
                g = g_all[:B]
                Jk = np.stack([(g_all[(k + 1) * B:(k + 2) * B] - g) / eps for k in range(3)], axis=-1)
            else:
                W, _ = self._shoot(rods, joints, tau, F, M, P, False)
                g = W[:, :3, 3] - P
                Jk = J
            err = np.linalg.norm(g, axis=1)
            if np.all(err < tol):
                return P, Jk, err
            step = np.linalg.solve(Jk, -g[..., None])[..., 0]
            n = np.linalg.norm(step, axis=1, keepdims=True)
            P = P + step * np.minimum(1.0, SHOOTING_MAX_STEP / np.maximum(n, 1e-300))
            if J is None:
                last_J = Jk
        W, _ = self._shoot(rods, joints, tau, F, M, P, False)
        return P, (J if J is not None else last_J), np.linalg.norm(W[:, :3, 3] - P, axis=1)

    def solve(self, joints: Array, tensions: Array, force: Array, moment: Array,
              tol: float = SHOOTING_TOL, max_iterations: int = SHOOTING_MAX_ITERATIONS,
              batch: int = SOLVE_BATCH) -> RodSolution:
        """Solve ``N`` static problems.

        Parameters
        ----------
        joints : (N, n_joints) [rad].  tensions : (N, n_tendons) [N], description order, >= 0.
        force, moment : (N, 3) external tip load in the base frame [N], [N m].
        tol : tip-position residual [m] of the shooting.
        """
        N = len(force)
        res_frames: list[list[Array]] = [[] for _ in self.rods]
        res_u: list[list[Array]] = [[] for _ in self.rods]
        res_v: list[list[Array]] = [[] for _ in self.rods]
        tips, conv = [], []
        for a in range(0, N, batch):
            sl = slice(a, min(N, a + batch))
            args = (joints[sl], tensions[sl], force[sl], moment[sl])
            B = len(args[2])
            P0 = self._shoot(self.coarse, args[0], np.zeros_like(args[1]), np.zeros((B, 3)), np.zeros((B, 3)),
                             np.zeros((B, 3)), False)[0][:, :3, 3]
            P, J, _ = self._newton(self.coarse, args, P0, None, tol, max_iterations)
            P, _, err = self._newton(self.rods, args, P, J, tol, max_iterations)
            W, nodes = self._shoot(self.rods, *args, P, True)
            tips.append(W)
            conv.append(err < max(10 * tol, 1e-10))
            for i, nd in enumerate(nodes):
                F4 = np.zeros((B, len(nd), 4, 4))
                F4[..., 3, 3] = 1.0
                for k, (R, p, _, _) in enumerate(nd):
                    F4[:, k, :3, :3], F4[:, k, :3, 3] = R, p
                res_frames[i].append(F4)
                res_u[i].append(np.stack([x[2] for x in nd], axis=1))
                res_v[i].append(np.stack([x[3] for x in nd], axis=1))
        return RodSolution([r.s_nodes for r in self.rods], [np.concatenate(f) for f in res_frames],
                           [np.concatenate(u) for u in res_u], [np.concatenate(v) for v in res_v],
                           np.concatenate(tips), np.concatenate(conv))


def solve_bvp_reference(robot: Robot, joints: Array, tensions: Array, force: Array, moment: Array,
                        nodes: int = 41, tol: float = 1e-10) -> tuple[Array, Array]:
    """One static problem of a robot with a single segment, solved by ``scipy.integrate.solve_bvp``.

    States ``y = [p, vec(R)]`` (12) along the segment, the unknown tip position ``P`` as a free
    parameter, and 15 boundary conditions ``p(0) = p_0``, ``R(0) = R_0``, ``p(L) = P``; the strains
    come from the same cut balance as :class:`CosseratRobot` (an independent collocation check
    of its shooting).  Returns the arc-length mesh (K,) and frames (K, 4, 4) in the base frame.
    """
    from scipy.integrate import solve_bvp
    if len(robot.segments) != 1:
        raise ValueError("the scipy reference handles robots with one segment")
    cr = CosseratRobot(robot, steps=2, coarse_steps=2)
    rod = cr.rods[0]
    seg = rod.seg
    W = np.eye(4)
    ji = 0
    for e in robot.elements:
        if isinstance(e, Revolute):
            W = W @ e.local(float(joints[ji]))
            ji += 1
        else:
            W = W @ e.origin
            break
    p0, R0 = W[:3, 3], W[:3, :3]
    tau = np.asarray(tensions, dtype=float)[None, :]
    F, M = np.asarray(force, dtype=float), np.asarray(moment, dtype=float)

    def offsets(s: Array) -> tuple[Array, Array, Array]:
        r = np.zeros((len(s), len(rod.paths), 3))
        dr = np.zeros_like(r)
        act = np.zeros((len(s), len(rod.paths)))
        for i, pth in enumerate(rod.paths):
            r[:, i], dr[:, i] = pth.routing.offsets(s)
            act[:, i] = s <= pth.end + 1e-12
        return r, dr, act

    def fun(s: Array, y: Array, par: Array) -> Array:
        K = len(s)
        p = y[:3].T
        R = y[3:].T.reshape(K, 3, 3)
        r, dr, act = offsets(s)
        u, v = rod.strains_at(R, p, r, dr, act, np.broadcast_to(F, (K, 3)), np.broadcast_to(M, (K, 3)),
                              np.broadcast_to(par, (K, 3)), np.repeat(tau, K, axis=0), np.zeros((K, 0)))
        dp = np.einsum("kij,kj->ki", R, v)
        dR = R @ hat(u)
        return np.concatenate([dp.T, dR.reshape(K, 9).T])

    def bc(ya: Array, yb: Array, par: Array) -> Array:
        return np.concatenate([ya[:3] - p0, ya[3:] - R0.ravel(), yb[:3] - par])

    s = np.linspace(0.0, seg.length, nodes)
    y0 = np.zeros((12, nodes))
    y0[:3] = (p0[:, None] + R0[:, 2:3] * s[None, :])
    y0[3:] = R0.ravel()[:, None]
    sol = solve_bvp(fun, bc, s, y0, p=p0 + R0[:, 2] * seg.length, tol=tol, max_nodes=20000)
    if not sol.success:
        raise RuntimeError(f"solve_bvp did not converge: {sol.message}")
    frames = np.zeros((len(sol.x), 4, 4))
    frames[:, :3, 3] = sol.y[:3].T
    frames[:, :3, :3] = sol.y[3:].T.reshape(-1, 3, 3)
    frames[:, 3, 3] = 1.0
    return sol.x, frames


def path_lengths(seg: Segment, paths: str, s: Array, u: Array, v: Array) -> Array:
    """Absolute lengths (N, m) of a segment's ``paths`` (``"strings"`` or ``"tendons"``) from strains.

    ``l_i = int_0^{end_i} |v + u x r_i + r_i'| ds``: the length of ``p + R r_i`` (its derivative is
    ``R (v + u x r_i + r_i')``), integrated by a cubic spline through the nodes ``s`` (error O(h^4)).
    """
    ps = seg.strings if paths == "strings" else seg.tendons
    out = np.zeros((u.shape[0], len(ps)))
    for i, p in enumerate(ps.paths):
        r, dr = p.routing.offsets(s)
        w = v + cross(u, r[None]) + dr[None]
        integrand = np.linalg.norm(w, axis=-1)  # (N, K)
        out[:, i] = CubicSpline(s, integrand, axis=1).integrate(0.0, p.end)
    return out
