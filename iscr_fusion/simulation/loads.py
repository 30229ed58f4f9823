"""Cosserat rods under loads anywhere along the robot: point forces and moments at any arc length,
distributed loads, tip loads and tendon tensions (the mechanics prior's simulator).

:class:`~iscr_fusion.simulation.cosserat.CosseratRobot` takes tip loads and tendon tensions, whose
cut balance needs only the unknown tip position.  Here the external loads distal of a cut are
summed as they are integrated: with ``N(s)`` the external force on the free body from ``s`` to
the tip and ``M_o(s)`` its moment about the base-frame origin (both in the base frame),

    N' = -f(s),              M_o' = -p(s) x f(s)                      (distributed load f [N/m])
    N(s_j^+) = N(s_j^-) - F_j,   M_o(s_j^+) = M_o(s_j^-) - M_j - p(s_j) x F_j     (point loads)

and the rod's internal wrench follows from the same cut balance as ``CosseratRobot``'s with
``F = N`` and the moment about ``p(s)`` equal to ``M_o - p x N`` (tendon terms unchanged).
``N(0) = F_tip + sum_j F_j + int f ds`` is known; the unknown ``M_o(0)`` is found by Newton
shooting (finite-difference Jacobian on a coarse rod, reused as a chord on the fine one, steps
limited to :data:`MAX_MOMENT_STEP` and guarded against NaN) on the tip condition
``M_o(L) = M_tip + p(L) x F_tip``.  Loads are scaled up in :data:`CONTINUATION` stages, each
solve starting from the last; samples whose residual stays above the tolerance are reported as
not converged (callers drop them).

Point loads sit on the RK4 nodes (the nearest one to the arc length asked for: with the default
100 steps, within 0.5 % of the segment length).  Distributed loads are uniform over a segment,
fixed in the base frame.  Revolute joints are rigid; every load is in the base frame [N, N m].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._typing import Array, IntArray
from ..kinematics.lie import cross, hat
from ..kinematics.robot import Revolute, Robot
from .cosserat import CosseratRobot, RodSolution, _SegmentRod

CONTINUATION = tuple(k / 8 for k in range(1, 9))
"""Load fractions solved in turn, each from the previous two solutions (a secant predictor)."""
SHOOTING_TOL = 1e-9
"""Residual [N m] of the tip moment condition, relative to ``1 + |loads|``."""
MAX_ITERATIONS = 30
"""Newton iterations per continuation stage (coarse and fine rod each)."""
FD_STEP = 1e-7
"""Finite-difference step [N m] of the coarse Jacobian."""
BACKTRACKS = 6
"""Halvings of a Newton step whose residual is larger than the last one's."""
MAX_MOMENT_STEP = 0.5
"""Largest Newton step of ``M_o(0)`` [N m] (scaled with the segments' ``EI / L``)."""


@dataclass
class Loads:
    """Loads of ``B`` static problems (base frame).

    ``tip_force``, ``tip_moment`` (B, 3) [N], [N m]; ``point_force``, ``point_moment`` (B, J, 3) at
    ``point_segment`` (B, J) (position in ``robot.segments``) and ``point_s`` (B, J) [m];
    ``distributed`` (B, S, 3) [N/m] per segment; ``tensions`` (B, m) [N] in description order;
    ``joints`` (B, n_joints) [rad].
    """

    tip_force: Array
    tip_moment: Array
    point_force: Array
    point_moment: Array
    point_segment: IntArray
    point_s: Array
    distributed: Array
    tensions: Array
    joints: Array

    @classmethod
    def zeros(cls, robot: Robot, B: int, points: int = 0) -> Loads:
        """No load on ``B`` problems, with room for ``points`` point loads each."""
        S = len(robot.segments)
        return cls(np.zeros((B, 3)), np.zeros((B, 3)), np.zeros((B, points, 3)), np.zeros((B, points, 3)),
                   np.zeros((B, points), dtype=int), np.zeros((B, points)), np.zeros((B, S, 3)),
                   np.zeros((B, len(robot.tendon_names))), np.zeros((B, len(robot.joints))))

    def __len__(self) -> int:
        return len(self.tip_force)

    def scaled(self, a: Array | float) -> Loads:
        """Every force, moment and tension times ``a`` (scalar or (B,)); joints unchanged."""
        a = np.asarray(a, dtype=float)
        a1 = a.reshape(-1, 1) if a.ndim else a
        a2 = a.reshape(-1, 1, 1) if a.ndim else a
        return Loads(self.tip_force * a1, self.tip_moment * a1, self.point_force * a2, self.point_moment * a2,
                     self.point_segment, self.point_s, self.distributed * a2, self.tensions * a1, self.joints)

    def take(self, idx: Any) -> Loads:
        """The problems ``idx``."""
        return Loads(self.tip_force[idx], self.tip_moment[idx], self.point_force[idx], self.point_moment[idx],
                     self.point_segment[idx], self.point_s[idx], self.distributed[idx], self.tensions[idx],
                     self.joints[idx])

    def magnitude(self) -> Array:
        """``1 + |F_tip| + |M_tip| + sum |F_j| + sum |M_j| + sum |f| L`` per problem (a residual scale)."""
        out: Array = (1.0 + np.linalg.norm(self.tip_force, axis=1) + np.linalg.norm(self.tip_moment, axis=1)
                + np.linalg.norm(self.point_force, axis=2).sum(1) + np.linalg.norm(self.point_moment, axis=2).sum(1)
                + np.linalg.norm(self.distributed, axis=2).sum(1))
        return out


class LoadedRod:
    """Cosserat model of a robot under :class:`Loads` (module docstring).

    Parameters
    ----------
    robot : the description (geometry, tendons, ``stiffness``).
    steps : RK4 steps per segment of the solution.  coarse_steps : RK4 steps of the rod whose
        finite-difference Newton solve seeds the fine one.
    """

    def __init__(self, robot: Robot, steps: int = 100, coarse_steps: int = 20) -> None:
        self.robot = robot
        self.steps = steps
        self._cr = CosseratRobot(robot, steps=steps, coarse_steps=coarse_steps)
        self.rods = self._cr.rods
        self.coarse = self._cr.coarse
        self._index = self._cr._index
        self.scale = min(float(r.Kbt[0]) / r.seg.length for r in self.rods) if self.rods else 1.0

    # ------------------------------------------------------------------ integration
    def _shoot(self, rods: list[_SegmentRod], loads: Loads, M0: Array, keep: bool
               ) -> tuple[Array, Array, list[list[tuple[Array, Array, Array, Array]]]]:
        """Integrate base to tip from ``M_o(0) = M0`` (B, 3): the tip frames (B, 4, 4), the residual
        ``M_o(L) - M_tip - p(L) x F_tip`` (B, 3) and, if ``keep``, per segment the node data."""
        B = len(M0)
        S = len(self.robot.segments)
        W = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
        N = (loads.tip_force + loads.point_force.sum(axis=1)
             + np.einsum("bsi,s->bi", loads.distributed, [r.seg.length for r in rods]))
        M = M0.copy()
        out = []
        ji = si = 0
        P0 = np.zeros((B, 3))
        for e in self.robot.elements:
            if isinstance(e, Revolute):
                W = W @ e.local(loads.joints[:, ji])
                ji += 1
                continue
            rod = rods[si]
            W = W @ e.origin
            own = loads.tensions[:, [self._index[n] for n in rod.own]] if rod.own else np.zeros((B, 0))
            dist = loads.tensions[:, [self._index[n] for n in rod.distal]] if rod.distal else np.zeros((B, 0))
            f = loads.distributed[:, si]
            on = loads.point_segment == si
            node = np.clip(np.rint(loads.point_s / rod.h).astype(int), 0, rod.steps)
            R, p = W[:, :3, :3].copy(), W[:, :3, 3].copy()
            nodes = []
            h = rod.h

            def deriv(Rs: Array, ps: Array, Ns: Array, Ms: Array, k2: int, rod: _SegmentRod = rod,
                      own: Array = own, dist: Array = dist, f: Array = f) -> tuple[Array, ...]:
                u, v = rod.strains(Rs, ps, k2, Ns, Ms, P0, own, dist)
                return Rs @ hat(u), np.einsum("bij,bj->bi", Rs, v), -f, -cross(ps, f), u, v

            for k in range(rod.steps + 1):
                hit = on & (node == k)
                if hit.any():  # point loads at this node: the cut passes them
                    Fj = np.where(hit[..., None], loads.point_force, 0.0)
                    Mj = np.where(hit[..., None], loads.point_moment, 0.0)
                    N = N - Fj.sum(axis=1)
                    M = M - Mj.sum(axis=1) - cross(p[:, None, :], Fj).sum(axis=1)
                if k == rod.steps:
                    break
                k2 = 2 * k
                d1 = deriv(R, p, N, M, k2)
                if keep:
                    nodes.append((R.copy(), p.copy(), d1[4], d1[5]))
                d2 = deriv(R + 0.5 * h * d1[0], p + 0.5 * h * d1[1], N + 0.5 * h * d1[2], M + 0.5 * h * d1[3], k2 + 1)
                d3 = deriv(R + 0.5 * h * d2[0], p + 0.5 * h * d2[1], N + 0.5 * h * d2[2], M + 0.5 * h * d2[3], k2 + 1)
                d4 = deriv(R + h * d3[0], p + h * d3[1], N + h * d3[2], M + h * d3[3], k2 + 2)
                R = R + h / 6.0 * (d1[0] + 2 * d2[0] + 2 * d3[0] + d4[0])
                p = p + h / 6.0 * (d1[1] + 2 * d2[1] + 2 * d3[1] + d4[1])
                N = N + h / 6.0 * (d1[2] + 2 * d2[2] + 2 * d3[2] + d4[2])
                M = M + h / 6.0 * (d1[3] + 2 * d2[3] + 2 * d3[3] + d4[3])
            U, _, Vt = np.linalg.svd(R)
            R = U @ Vt
            if keep:
                u, v = rod.strains(R, p, 2 * rod.steps, N, M, P0, own, dist)
                nodes.append((R.copy(), p.copy(), u, v))
            W = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
            W[:, :3, :3], W[:, :3, 3] = R, p
            out.append(nodes)
            si += 1
        assert si == S
        g = M - loads.tip_moment - cross(W[:, :3, 3], loads.tip_force)
        return W, g, out

    def _straight_moment(self, loads: Loads) -> Array:
        """``M_o(0)`` if the robot stayed straight: the loads' moments about the origin at the straight positions."""
        B = len(loads)
        x0 = np.zeros((B, self.robot.state_size))
        for j, jt in enumerate(self.robot.joints):
            x0[:, self.robot.slices[jt.name].start] = loads.joints[:, j]
        F = self.robot.backbone(x0, 2)  # (B, 2 S, 4, 4): each segment's base and end
        base, end = F[:, 0::2, :3, 3], F[:, 1::2, :3, 3]
        L = np.array([r.seg.length for r in self.rods])
        tangent = (end - base) / L[None, :, None]
        M = loads.tip_moment + cross(end[:, -1], loads.tip_force) + loads.point_moment.sum(axis=1)
        seg = loads.point_segment
        pj = np.take_along_axis(base, seg[..., None], axis=1) + \
            np.take_along_axis(tangent, seg[..., None], axis=1) * loads.point_s[..., None]
        M = M + cross(pj, loads.point_force).sum(axis=1)
        mid = 0.5 * (base + end)
        out: Array = M + cross(mid, loads.distributed * L[None, :, None]).sum(axis=1)
        return out

    def _newton(self, rods: list[_SegmentRod], loads: Loads, M: Array, J: Array | None
                ) -> tuple[Array, Array, Array]:
        """Newton on ``g(M_o(0))``; with ``J`` given it is reused (a chord method)."""
        B = len(M)
        tol = SHOOTING_TOL * loads.magnitude()
        cap = MAX_MOMENT_STEP * self.scale
        eps = FD_STEP
        Jk = J
        err = np.full(B, np.inf)
        for _ in range(MAX_ITERATIONS):
            if J is None:
                MM = np.concatenate([M] + [M + eps * np.eye(3)[k] for k in range(3)])
                big = _repeat(loads, 4)
                _, g_all, _ = self._shoot(rods, big, MM, False)
                g = g_all[:B]
                Jk = np.stack([(g_all[(k + 1) * B:(k + 2) * B] - g) / eps for k in range(3)], axis=-1)
            else:
                _, g, _ = self._shoot(rods, loads, M, False)
            err = np.linalg.norm(g, axis=1)
            if np.all((err < tol) | ~np.isfinite(err)):
                break
            assert Jk is not None
            ok = np.asarray(np.isfinite(g).all(axis=1) & np.isfinite(Jk).all(axis=(1, 2)), dtype=bool)
            Jsafe = np.where(ok[:, None, None], Jk, np.eye(3))
            step = np.linalg.solve(Jsafe, -np.where(ok[:, None], g, 0.0)[..., None])[..., 0]
            n = np.linalg.norm(step, axis=1, keepdims=True)
            step = np.where(np.isfinite(step), step * np.minimum(1.0, cap / np.maximum(n, 1e-300)), 0.0)
            step = np.where((err >= tol)[:, None], step, 0.0)
            for _ in range(BACKTRACKS):  # halve the step where the residual would grow
                _, g_try, _ = self._shoot(rods, loads, M + step, False)
                worse = np.asarray(~(np.linalg.norm(g_try, axis=1) < err) & (err >= tol), dtype=bool)
                if not worse.any():
                    break
                step = np.where(worse[:, None], 0.5 * step, step)
            M = M + step
        assert Jk is not None
        return M, Jk, err

    def solve(self, loads: Loads, continuation: tuple[float, ...] = CONTINUATION) -> RodSolution:
        """Solve every problem of ``loads``; ``converged`` marks those whose shooting met its tolerance.

        ``continuation``: the load fractions solved in turn on the coarse rod (one stage is enough
        for small loads)."""
        M = self._straight_moment(loads.scaled(continuation[0]))
        J: Array | None = None
        prev: tuple[float, Array] = (0.0, self._straight_moment(loads.scaled(0.0)))
        last_a = 0.0
        for a in continuation:
            if last_a > 0.0:  # secant prediction from the last two stages
                a0, M0 = prev
                prev = (last_a, M)
                M = M + (M - M0) * (a - last_a) / (last_a - a0)
            M, J, _ = self._newton(self.coarse, loads.scaled(a), M, None)
            if last_a == 0.0:
                prev = (0.0, prev[1])
            last_a = a
        M, _, err = self._newton(self.rods, loads, M, J)
        W, g, nodes = self._shoot(self.rods, loads, M, True)
        err = np.linalg.norm(g, axis=1)
        conv = (err < 10 * SHOOTING_TOL * loads.magnitude()) & np.isfinite(W).all(axis=(1, 2))
        frames, us, vs = [], [], []
        B = len(loads)
        for nd in nodes:
            F4 = np.zeros((B, len(nd), 4, 4))
            F4[..., 3, 3] = 1.0
            for k, (R, p, _, _) in enumerate(nd):
                F4[:, k, :3, :3], F4[:, k, :3, 3] = R, p
            frames.append(F4)
            us.append(np.stack([x[2] for x in nd], axis=1))
            vs.append(np.stack([x[3] for x in nd], axis=1))
        return RodSolution([r.s_nodes for r in self.rods], frames, us, vs, W, conv)


def _repeat(loads: Loads, k: int) -> Loads:
    """``loads`` stacked ``k`` times (the finite-difference columns of one Newton step)."""
    return Loads(*(np.concatenate([getattr(loads, f)] * k) for f in (
        "tip_force", "tip_moment", "point_force", "point_moment", "point_segment", "point_s", "distributed",
        "tensions", "joints")))
