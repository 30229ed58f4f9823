"""Consistency statistics: NIS per degree of freedom against its chi-square band.

A consistent filter's normalised innovations squared ``y^T S^-1 y`` are chi-square
distributed with the innovation's dimension as degrees of freedom; their sum over a run is
chi-square with the total dof, so the mean per dof has the 95% band
``chi2.ppf([0.025, 0.975], total) / total``.
"""

from __future__ import annotations

import numpy as np

from ..estimation.types import NisTally


def chi2_band(total_dof: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the mean per dof of chi-square samples with ``total_dof`` dof in all."""
    from scipy.stats import chi2  # imported on use: the commands that print no NIS start faster
    a = 0.5 * (1.0 - probability)
    lo, hi = np.asarray(chi2.ppf([a, 1.0 - a], total_dof), dtype=float) / total_dof
    return float(lo), float(hi)


def nis_statistics(nis: list[tuple[float, int]] | NisTally) -> dict[str, float]:
    """Mean NIS per degree of freedom with its 95% band, and the fraction above the 97.5% quantile
    (of every (nis, dof), or of a streamed run's :class:`~iscr_fusion.estimation.types.NisTally`)."""
    if isinstance(nis, NisTally):
        if not nis.count:
            return {"count": 0}
        lo, hi = chi2_band(nis.dof_sum)
        return {"count": nis.count, "mean_per_dof": nis.nis_sum / nis.dof_sum, "band_lo": lo, "band_hi": hi,
                "fraction_above_97.5": nis.above / nis.count}
    if not nis:
        return {"count": 0}
    from scipy.stats import chi2
    d2 = np.array([a for a, _ in nis])
    dof = np.array([b for _, b in nis])
    total = int(dof.sum())
    lo, hi = chi2_band(total)
    above = float(np.mean(d2 > chi2.ppf(0.975, dof)))
    return {"count": len(nis), "mean_per_dof": float(d2.sum() / total), "band_lo": lo,
            "band_hi": hi, "fraction_above_97.5": above}
