"""PNG plots (matplotlib, Agg backend): tip error with its 2-sigma band, backbone error along arc
length [m] with its 2-sigma band, NEES over time with the band of its mean, and several methods
compared.  Read at a glance: colours from the colour-blind-safe Okabe–Ito palette
(:data:`OKABE_ITO`, one per method), every band a title names drawn, every axis labelled with
its unit, the estimates' frame in the titles, legends outside the data (:func:`legend_outside`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.stats import chi2

from ..evaluation.metrics import Evaluation

if TYPE_CHECKING:
    from matplotlib.figure import Figure

OKABE_ITO = ("#E69F00", "#56B4E9", "#009E73", "#0072B2", "#D55E00", "#CC79A7", "#F0E442", "#000000")
"""The Okabe–Ito palette (orange, sky blue, bluish green, blue, vermillion, reddish purple, yellow,
black): distinguishable with every common colour-vision deficiency."""
COLORS = {"smoother": "#009E73", "ekf": "#E69F00", "static": "#000000", "smoother_tuned": "#0072B2",
          "ekf_tuned": "#D55E00"}
"""A fixed Okabe–Ito colour per method of the demo (others take the palette's next unused one)."""
BAND = "#56B4E9"
"""The colour of drawn bands (sky blue)."""
DPI = 110
TRAIL_S = 1.0
"""Window [s] of the moving RMS drawn over each method's raw error in the comparison."""


def _pyplot() -> Any:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig: Figure, path: Path) -> Path:
    """Lay out, save as PNG (legends outside the axes included) and close a figure; returns the path."""
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    _pyplot().close(fig)
    return path


def _frame(frame: str | None) -> str:
    return f"frame '{frame}'" if frame else "the base frame"


def legend_outside(ax: Any, **kw: Any) -> Any:
    """The legend to the right of the axes, outside the data."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8, **kw)


def method_colors(names: list[str]) -> dict[str, str]:
    """A distinct Okabe–Ito colour per name: :data:`COLORS` first, then the palette's unused ones in order."""
    out = {n: COLORS[n] for n in names if n in COLORS}
    free = [c for c in OKABE_ITO if c not in out.values()]
    for n in names:
        if n not in out:
            out[n] = free.pop(0) if free else OKABE_ITO[len(out) % len(OKABE_ITO)]
    return out


PLOTS = ("tip_error", "backbone_error", "nees")
"""The PNGs :func:`plot` writes, ``<name>_<plot>.png``."""


def plot_files(name: str) -> list[str]:
    """The file names :func:`plot` writes for ``name`` (every one, always)."""
    return [f"{name}_{p}.png" for p in PLOTS]


def plot(ev: Evaluation, out_dir: Path, name: str = "estimate", frame: str | None = None) -> list[Path]:
    """PNG plots (:func:`plot_files`): tip error over time with +-2 sigma, error along the backbone
    (a note when the truth has no backbone), NEES over time; ``frame``: the estimates' frame
    (None: named "the base frame")."""
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = {"tip_error": tip_error_figure(ev, name, frame), "backbone_error": backbone_figure(ev, name, frame),
            "nees": nees_figure(ev, name)}
    return [save_figure(figs[p], out_dir / f"{name}_{p}.png") for p in PLOTS]


def tip_error_figure(ev: Evaluation, name: str, frame: str | None = None) -> Figure:
    """Tip position error (truth - estimate) per axis of ``frame`` [mm] over time, with the 2-sigma band
    ``+-2 sqrt(P_ii)`` of the tip covariance."""
    plt = _pyplot()
    t = np.array(ev.series["t_s"])
    e = np.array(ev.series["tip_error_xyz_mm"])
    s = np.array(ev.series["tip_sigma_xyz_mm"])
    fig, axs = plt.subplots(3, 1, figsize=(9.5, 6.5), sharex=True)
    for k, ax in enumerate(axs):
        ax.fill_between(t, -2 * s[:, k], 2 * s[:, k], color=BAND, alpha=0.35, lw=0, label="2-sigma band")
        ax.plot(t, e[:, k], color="#000000", lw=0.8, label="error")
        ax.set_ylabel(f"{'xyz'[k]} error [mm]")
        ax.grid(alpha=0.3)
    legend_outside(axs[0])
    axs[0].set_title(f"{name}: tip position error (truth - estimate) in {_frame(frame)}, with its 2-sigma band")
    axs[-1].set_xlabel("time [s]")
    out: Figure = fig
    return out


def backbone_figure(ev: Evaluation, name: str, frame: str | None = None) -> Figure:
    """RMS position error along the backbone against arc length [m], with the 2-sigma band
    ``2 sqrt(mean_t tr Sigma)`` when the covariances are known (``evaluate --robot``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.8))
    arc = ev.series.get("backbone_arc_m") or []
    sigma = ev.series.get("backbone_sigma_mm") or []
    band = bool(sigma) and len(sigma) == len(ev.backbone_rms_mm)
    if ev.backbone_rms_mm and len(arc) == len(ev.backbone_rms_mm):
        if band:
            ax.fill_between(arc, 0.0, 2.0 * np.asarray(sigma), color=BAND, alpha=0.35, lw=0,
                            label="2-sigma band (2 sqrt(tr Sigma))")
        ax.plot(arc, ev.backbone_rms_mm, marker=".", color="#000000", lw=1.0, label="RMS error")
        legend_outside(ax)
    else:
        ax.text(0.5, 0.5, "no backbone truth at the estimate stamps", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_xlabel("arc length along the backbone [m]")
    ax.set_ylabel("RMS position error [mm]")
    ax.set_ylim(bottom=0.0)
    what = "with its 2-sigma band" if band else "(no covariance: give --robot for the 2-sigma band)"
    ax.set_title(f"{name}: backbone error along arc length in {_frame(frame)} {what}")
    ax.grid(alpha=0.3)
    out: Figure = fig
    return out


def nees_figure(ev: Evaluation, name: str) -> Figure:
    """Tip position NEES over time, its mean with the 95% band of the mean the title names, and the
    97.5% quantile of a single sample."""
    plt = _pyplot()
    t = np.array(ev.series["t_s"])
    fig, ax = plt.subplots(figsize=(9.5, 3.8))
    lo, hi = ev.nees_position_band
    ax.axhspan(lo, hi, color=BAND, alpha=0.35, lw=0, label=f"95% band of the mean ({lo:.2f}..{hi:.2f})")
    ax.semilogy(t, np.maximum(ev.series["nees_position"], 1e-6), lw=0.6, color="#999999", label="NEES per sample")
    ax.axhline(ev.nees_position, color="#D55E00", lw=1.4, label=f"mean ({ev.nees_position:.2f})")
    ax.axhline(3.0, color="#000000", lw=0.8, label="expected (3)")
    ax.axhline(chi2.ppf(0.975, 3), color="#0072B2", ls="--", lw=0.8, label="97.5% of one sample")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tip position NEES (3 dof)")
    ax.set_title(f"{name}: tip position NEES, mean {ev.nees_position:.2f}, 95% band of the mean "
                 f"{lo:.2f}..{hi:.2f}")
    legend_outside(ax)
    ax.grid(alpha=0.3)
    out: Figure = fig
    return out


def _moving_rms(t: np.ndarray, e: np.ndarray, window_s: float) -> np.ndarray:
    """RMS of ``e`` over the trailing ``window_s`` seconds at each sample."""
    c = np.r_[0.0, np.cumsum(e * e)]
    start = np.searchsorted(t, t - window_s, side="left")
    n = np.arange(1, len(t) + 1) - start
    out: np.ndarray = np.sqrt((c[1:] - c[start]) / np.maximum(n, 1))
    return out


def comparison_figure(evs: dict[str, Evaluation], labels: dict[str, str], title: str,
                      shade: tuple[float, float] | None = None, shade_label: str = "",
                      frame: str | None = None) -> Figure:
    """Tip position error [mm] over time of several methods: each raw error faint, its moving RMS
    over :data:`TRAIL_S` bold, one Okabe–Ito colour per method; the legend outside the data."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 4.0))
    colors = method_colors(list(evs))
    if shade is not None:
        ax.axvspan(shade[0], shade[1], color="#999999", alpha=0.15, lw=0, label=shade_label)
    for name, ev in evs.items():
        t = np.asarray(ev.series["t_s"], dtype=float)
        e = np.asarray(ev.series["tip_error_mm"], dtype=float)
        ax.plot(t, e, lw=0.5, alpha=0.3, color=colors[name])
        ax.plot(t, _moving_rms(t, e, TRAIL_S), lw=1.6, color=colors[name],
                label=f"{labels.get(name, name)}: RMS {ev.tip_position.rms:.2f} mm")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tip position error [mm]")
    ax.set_ylim(bottom=0.0)
    ax.set_title(f"{title}\n({_frame(frame)}; faint: error per sample, bold: {TRAIL_S:g} s moving RMS)",
                 fontsize=10)
    ax.grid(alpha=0.3)
    legend_outside(ax)
    out: Figure = fig
    return out


def comparison_plot(evs: dict[str, Evaluation], labels: dict[str, str], out: Path, title: str,
                    shade: tuple[float, float] | None = None, shade_label: str = "", frame: str | None = None) -> Path:
    """Tip position error over time of several methods in one PNG (``out/comparison_tip_error.png``,
    :func:`comparison_figure`)."""
    return save_figure(comparison_figure(evs, labels, title, shade, shade_label, frame),
                       out / "comparison_tip_error.png")


def design_plot(tips: np.ndarray, std_before: np.ndarray, std_after: np.ndarray, out: Path, title: str,
                straight: tuple[float, float] | None = None) -> Path:
    """Predicted tip std over the workspace before and after a routing design, in one PNG.

    Left and middle: the workspace's tip positions ``tips`` (K, 3) [m] seen from above (x, y),
    coloured by the tip std [mm] before and after on one colour scale.  Right: the std of every
    shape before and after, shapes sorted by their std before, with the medians and (``straight``:
    before, after) the straight robot's.
    """
    plt = _pyplot()
    b, a = np.asarray(std_before, dtype=float), np.asarray(std_after, dtype=float)
    finite = np.concatenate([b[np.isfinite(b)], a[np.isfinite(a)]])
    vmax = float(finite.max()) if finite.size else 1.0
    fig, axs = plt.subplots(1, 3, figsize=(14, 4.8), layout="constrained",
                            gridspec_kw={"width_ratios": [1, 1, 1.25]})
    xy = np.asarray(tips, dtype=float)[:, :2] * 1e3
    sc = None
    for ax, v, name in ((axs[0], b, "before"), (axs[1], a, "after")):
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=np.where(np.isfinite(v), v, vmax), cmap="viridis", vmin=0.0,
                        vmax=vmax, s=28, edgecolors="k", linewidths=0.3)
        ax.set_title(f"{name}: median {np.median(v):.2f} mm")
        ax.set_xlabel("tip x [mm] (seen from above)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axs[0].set_ylabel("tip y [mm]")
    fig.colorbar(sc, ax=axs[1], label="predicted tip std [mm]", shrink=0.9)
    order = np.argsort(b)
    k = np.arange(len(b))
    axs[2].plot(k, b[order], "o-", ms=3, lw=0.8, color="#E69F00", label="before")
    axs[2].plot(k, a[order], "o-", ms=3, lw=0.8, color="#0072B2", label="after")
    if straight is not None:
        axs[2].axhline(straight[0], color="#E69F00", ls="--", lw=0.8, label=f"straight, before ({straight[0]:.2f})")
        axs[2].axhline(straight[1], color="#0072B2", ls="--", lw=0.8, label=f"straight, after ({straight[1]:.2f})")
    axs[2].set_ylim(bottom=0.0)
    axs[2].set_xlabel("workspace shape (sorted by std before)")
    axs[2].set_ylabel("predicted tip std [mm]")
    axs[2].legend(loc="upper left", fontsize=8)
    axs[2].grid(alpha=0.3)
    fig.suptitle(title, fontsize=11)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return out
