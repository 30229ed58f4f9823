"""Marginal covariances of the smoother's chain by a Kalman filter and an RTS smoother.

The smoother's factor graph is a chain: a prior on the first state, one process factor between
consecutive states and measurement factors on single states.  Linearised at the optimum (each
state's readings ``z ~ h(x*) + H (x - x*)``), its marginal covariances are those of the
Rauch–Tung–Striebel smoother of that linear model, computed in covariance form: the process noise
``Q`` is added, never inverted, so a tiny ``Q`` (a mode the recording holds still) stays well
conditioned where the information form that ``gtsam.Marginals`` factorises does not.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import lapack

from .._typing import Array
from .models import SensorSuite, StateLayout
from .propagate import symmetrize

MIN_DT = 1e-6
"""Seconds: states with equal stamps still get a positive-definite ``Q`` (as the process factor)."""


def chain_marginals(layout: StateLayout, times: Sequence[int], attached: Sequence[Sequence[dict[str, float]]],
                    means: Sequence[Array]) -> list[Array]:
    """Marginal covariance of every state of the chain (see the module docstring)."""
    suite = SensorSuite(layout)
    _, P0 = layout.prior()
    pred: list[tuple[Array, Array]] = []
    filt: list[Array] = []
    P = P0
    for k, t in enumerate(times):
        F = np.eye(layout.size)
        if k:
            F, Q = layout.process(max((t - times[k - 1]) * 1e-9, MIN_DT))
            P = symmetrize(F @ P @ F.T + Q)
        pred.append((F, P))
        rows_H, rows_s = [], []
        for readings in attached[k]:
            for model, names, _ in suite.split(readings).groups:
                ev = model.evaluate(means[k], names)
                rows_H.append(ev.H)
                rows_s.append(ev.sigma)
        if rows_H:
            H = np.vstack(rows_H)
            R = np.diag(np.concatenate(rows_s) ** 2)
            HP = H @ P
            _, W, info = lapack.dposv(HP @ H.T + R, HP, lower=1)
            if info:
                raise np.linalg.LinAlgError(f"innovation covariance of state {k} not positive definite")
            K = W.T
            A = np.eye(layout.size) - K @ H
            P = symmetrize(A @ P @ A.T + K @ R @ K.T)
        filt.append(P)
    out = [filt[-1]]
    for k in range(len(times) - 2, -1, -1):
        F, Pp = pred[k + 1]
        Pf = filt[k]
        G = np.linalg.solve(Pp, F @ Pf).T  # Pf F^T Pp^-1
        out.append(symmetrize(Pf + G @ (out[-1] - Pp) @ G.T))
    return out[::-1]
