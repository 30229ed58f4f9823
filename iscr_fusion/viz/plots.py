"""PNG plots (matplotlib, Agg backend): tip error with its 2-sigma envelope, backbone error
along arc length, NEES over time, and several methods compared."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.stats import chi2

from ..evaluation.metrics import Evaluation

if TYPE_CHECKING:
    from matplotlib.figure import Figure

COLORS = {"smoother": "tab:green", "ekf": "tab:orange", "static": "tab:gray"}
DPI = 110


def _pyplot() -> Any:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig: Figure, path: Path) -> Path:
    """Lay out, save as PNG and close a figure; returns the path."""
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    _pyplot().close(fig)
    return path


PLOTS = ("tip_error", "backbone_error", "nees")
"""The PNGs :func:`plot` writes, ``<name>_<plot>.png``."""


def plot_files(name: str) -> list[str]:
    """The file names :func:`plot` writes for ``name`` (every one, always)."""
    return [f"{name}_{p}.png" for p in PLOTS]


def plot(ev: Evaluation, out_dir: Path, name: str = "estimate") -> list[Path]:
    """PNG plots (:func:`plot_files`): tip error over time with +-2 sigma, error along the backbone
    (a note when the truth has no backbone), NEES over time."""
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []

    def save(fig: Figure, suffix: str) -> None:
        paths.append(save_figure(fig, out_dir / f"{name}_{suffix}.png"))

    t = np.array(ev.series["t_s"])
    e = np.array(ev.series["tip_error_xyz_mm"])
    s = np.array(ev.series["tip_sigma_xyz_mm"])
    fig, axs = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    for k, ax in enumerate(axs):
        ax.fill_between(t, -2 * s[:, k], 2 * s[:, k], color="tab:orange", alpha=0.3, label="+-2 sigma")
        ax.plot(t, e[:, k], color="k", lw=0.8, label="error")
        ax.set_ylabel(f"{'xyz'[k]} error [mm]")
        ax.grid(alpha=0.3)
    axs[0].legend(loc="upper right")
    axs[0].set_title(f"{name}: tip position error (truth - estimate) with its 2-sigma envelope")
    axs[-1].set_xlabel("time [s]")
    save(fig, "tip_error")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    if ev.backbone_rms_mm:
        ax.plot(ev.backbone_arc, ev.backbone_rms_mm, marker=".")
    else:
        ax.text(0.5, 0.5, "no backbone truth at the estimate stamps", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_xlabel("arc length [segment index + fraction]")
    ax.set_ylabel("RMS position error [mm]")
    ax.set_title(f"{name}: backbone error along arc length")
    ax.grid(alpha=0.3)
    save(fig, "backbone_error")
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.semilogy(t, np.maximum(ev.series["nees_position"], 1e-6), lw=0.7, label="tip position NEES")
    ax.axhline(3.0, color="k", lw=0.8, label="expected (3)")
    ax.axhline(chi2.ppf(0.975, 3), color="r", ls="--", lw=0.8, label="97.5% (single sample)")
    ax.set_xlabel("time [s]")
    ax.set_title(f"{name}: NEES {ev.nees_position:.2f}, band of the mean {ev.nees_position_band[0]:.2f}.."
                 f"{ev.nees_position_band[1]:.2f}")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    save(fig, "nees")
    return paths


def comparison_plot(evs: dict[str, Evaluation], labels: dict[str, str], out: Path, title: str,
                    shade: tuple[float, float] | None = None, shade_label: str = "") -> Path:
    """Tip position error over time of several methods in one PNG (``out/comparison_tip_error.png``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.8))
    for name, ev in evs.items():
        ax.plot(ev.series["t_s"], ev.series["tip_error_mm"], lw=0.8, color=COLORS.get(name),
                label=f"{labels.get(name, name)}: RMS {ev.tip_position.rms:.2f} mm")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tip position error [mm]")
    ax.set_title(title)
    if shade is not None:
        ax.axvspan(shade[0], shade[1], color="tab:blue", alpha=0.07, label=shade_label)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    return save_figure(fig, out / "comparison_tip_error.png")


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
    axs[2].plot(k, b[order], "o-", ms=3, lw=0.8, color="tab:gray", label="before")
    axs[2].plot(k, a[order], "o-", ms=3, lw=0.8, color="tab:green", label="after")
    if straight is not None:
        axs[2].axhline(straight[0], color="tab:gray", ls="--", lw=0.8, label=f"straight, before ({straight[0]:.2f})")
        axs[2].axhline(straight[1], color="tab:green", ls="--", lw=0.8, label=f"straight, after ({straight[1]:.2f})")
    axs[2].set_ylim(bottom=0.0)
    axs[2].set_xlabel("workspace shape (sorted by std before)")
    axs[2].set_ylabel("predicted tip std [mm]")
    axs[2].legend(loc="upper left", fontsize=8)
    axs[2].grid(alpha=0.3)
    fig.suptitle(title, fontsize=11)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return out
