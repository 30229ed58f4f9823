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

from .._typing import Array
from .kalman import MIN_DT, joseph_update, predict, rts_step
from .models import SensorSuite, StateLayout


def chain_marginals(layout: StateLayout, times: Sequence[int], attached: Sequence[Sequence[dict[str, float]]],
                    means: Sequence[Array]) -> list[Array]:
    """Marginal covariance of every state of the chain (see the module docstring): the Kalman filter
    (:func:`~iscr_fusion.estimation.kalman.predict`, :func:`~iscr_fusion.estimation.kalman.joseph_update`)
    forward and the RTS smoother (:func:`~iscr_fusion.estimation.kalman.rts_step`) back, covariances only
    (``numpy.linalg.LinAlgError`` where a covariance is not positive definite)."""
    suite = SensorSuite(layout)
    x, P = layout.prior()  # x stays zero: only the covariances are wanted
    pred: list[tuple[Array, Array]] = []
    filt: list[Array] = []
    for k, t in enumerate(times):
        F = np.eye(layout.size)
        if k:
            F, Q = layout.process(max((t - times[k - 1]) * 1e-9, MIN_DT))
            x, P = predict(x, P, F, Q)
        pred.append((F, P))
        rows_H, rows_s = [], []
        for readings in attached[k]:
            for model, names, _ in suite.split(readings).groups:
                ev = model.evaluate(means[k], names)
                rows_H.append(ev.H)
                rows_s.append(ev.sigma)
        if rows_H:
            H = np.vstack(rows_H)
            r = np.concatenate(rows_s) ** 2
            P = joseph_update(x, P, H, r, np.zeros(len(r))).P
        filt.append(P)
    out = [filt[-1]]
    for k in range(len(times) - 2, -1, -1):
        F, Pp = pred[k + 1]
        Pf = filt[k]
        out.append(rts_step(Pf, Pp, F @ Pf, out[-1])[1])
    return out[::-1]
