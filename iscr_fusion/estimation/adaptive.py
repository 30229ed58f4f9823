"""Adaptive process noise for the tracker (``TrackerParams(adaptive=True)``, ``track --adaptive``).

Covariance matching over a window of recent innovations (Mehra 1972; Mohamed & Schwarz 1999):
the process noise of every *block* of the state (a segment's coefficients, a joint; with
constant velocity, their rates with them) is the description's ``Q`` times a scale ``a_b``,
chosen so that the innovations of the sensors that observe the block have, over the last
``WINDOW`` updates, the covariance the filter predicts for them:

``sum_k |y_k|^2 = sum_k tr(H_k (P_k^- - a Q_k) H_k^T + R_k) + a sum_k tr(H_k Q_k H_k^T)``

(``y_k`` the block's innovation, ``H_k`` its rows, ``P_k^-`` the prior covariance that included
``a Q_k``), solved for ``a`` and clipped to ``[1 / BOUND, BOUND]``; a block without readings
in the window keeps its scale.  The filter then predicts with ``D Q D``, ``D = diag(sqrt(a))``.
Tendon biases keep the description's noise.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np

from .._typing import Array, IntArray
from .models import Evaluation, Model, StateLayout

WINDOW = 50
"""Updates per block over which the innovations are matched."""
CLIP = 5.0
"""Normalised innovations are clipped at this many standard deviations for the matching."""
BOUND = 1e4
"""The scale of a block's process noise stays within ``[1 / BOUND, BOUND]`` of the description's."""


class AdaptiveProcessNoise:
    """Per-block process-noise scales matched to the recent innovations (see the module docstring)."""

    def __init__(self, layout: StateLayout, window: int = WINDOW, bound: float = BOUND) -> None:
        self.layout = layout
        self.window = int(window)
        self.bound = float(bound)
        robot = layout.robot
        n = layout.n_q
        cv = layout.motion == "constant_velocity"
        self.blocks: dict[str, IntArray] = {}
        for e in robot.elements:
            sl = robot.slices[e.name]
            idx = np.arange(sl.start, sl.stop)
            self.blocks[e.name] = np.concatenate([idx, idx + n]) if cv else idx
        self.scale = {b: 1.0 for b in self.blocks}
        self._hist: dict[str, deque[tuple[float, float]]] = {b: deque(maxlen=self.window) for b in self.blocks}
        self._Q0: Array | None = None
        self._fresh: set[str] = set()

    def state_scales(self) -> Array:
        """``sqrt(a)`` of every estimation state (1 for the biases)."""
        d = np.ones(self.layout.size)
        for b, idx in self.blocks.items():
            d[idx] = np.sqrt(self.scale[b])
        return d

    def process(self, Q: Array) -> Array:
        """The process covariance to predict with: ``D Q D`` for the description's ``Q``."""
        self._Q0 = Q
        self._fresh = set(self.blocks)
        d = self.state_scales()
        out: Array = Q * np.outer(d, d)
        return out

    def observe(self, groups: Sequence[tuple[Model, list[str], Array]], evs: Sequence[Evaluation],
                P_prior: Array) -> None:
        """At an update, before the gate: ``groups`` the readings by model ``(model, names, z)``,
        ``evs`` the models evaluated at the prior mean, ``P_prior`` the prior covariance.

        Every reading counts (a pace change makes the gate reject whole groups, which must raise
        the noise, not hide it); each normalised innovation is clipped at ``CLIP`` so that a
        glitch cannot inflate the noise."""
        for (model, names, z), ev in zip(groups, evs):
            y = z - ev.h
            HP = ev.H @ P_prior
            s_ii = np.einsum("ij,ij->i", HP, ev.H) + ev.sigma**2
            y = np.clip(y, -CLIP * np.sqrt(s_ii), CLIP * np.sqrt(s_ii)) / ev.sigma  # whitened by R
            s_ii = s_ii / ev.sigma**2
            rows_of: dict[str, list[int]] = {}
            for i, nm in enumerate(names):
                block = self._block_of(model, nm)
                if block is not None:
                    rows_of.setdefault(block, []).append(i)
            for block, rows in rows_of.items():
                Hb = ev.H[rows]
                hq = 0.0
                if self._Q0 is not None and block in self._fresh:  # its first update since the prediction
                    Hw = Hb / ev.sigma[rows, None]
                    hq = float(np.einsum("ij,jk,ik->", Hw, self._Q0, Hw))
                    self._fresh.discard(block)
                a = self.scale[block]
                tr = float(np.sum(s_ii[rows]))
                w = 1.0 / tr**2  # weighted least squares: |y|^2 has variance ~ tr(S)^2
                num = float(y[rows] @ y[rows]) - tr + a * hq
                hist = self._hist[block]
                hist.append((w * num, w * hq))
                den = sum(h for _, h in hist)
                if den > 0:
                    self.scale[block] = float(np.clip(sum(v for v, _ in hist) / den, 1.0 / self.bound, self.bound))

    def _block_of(self, model: Model, name: str) -> str | None:
        seg = getattr(model, "segment", None)
        if seg is not None:
            return str(seg.name)
        return name if name in self.blocks else None

    def summary(self) -> str:
        """The current scales, for the run summary."""
        return ", ".join(f"{b} x{a:.3g}" for b, a in self.scale.items())
