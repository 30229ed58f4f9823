"""The plots read at a glance: Okabe–Ito colours (distinct per method), the band a title names drawn,
y labels everywhere, the backbone against arc length [m] with its 2-sigma band, the frame in the
titles, legends outside the data."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.colors import to_hex
from matplotlib.patches import Polygon, Rectangle

from iscr_fusion.evaluation.metrics import ErrorStats, Evaluation
from iscr_fusion.viz.plots import (
    OKABE_ITO,
    backbone_figure,
    comparison_figure,
    nees_figure,
    plot,
    tip_error_figure,
)


def _ev(seed: int, band: bool = True) -> Evaluation:
    rng = np.random.default_rng(seed)
    n, k = 200, 42
    t = np.arange(n) * 0.05
    e = rng.normal(scale=2.0, size=(n, 3))
    series = {"t_s": t.tolist(), "tip_error_mm": np.linalg.norm(e, axis=1).tolist(), "tip_error_xyz_mm": e.tolist(),
              "tip_sigma_xyz_mm": np.full((n, 3), 2.0).tolist(), "nees_position": rng.chisquare(3, n).tolist(),
              "backbone_arc_m": np.linspace(0.0, 0.5, k).tolist()}
    if band:
        series["backbone_sigma_mm"] = np.linspace(0.1, 6.0, k).tolist()
    pos = np.linalg.norm(e, axis=1)
    return Evaluation(n, ErrorStats.of(pos, "mm"), ErrorStats.of(pos / 10, "deg"), np.linspace(0.1, 5.0, k).tolist(),
                      np.r_[np.linspace(0, 1, 21), 1 + np.linspace(0, 1, 21)].tolist(), 3.1, (2.5, 3.6), 6.2,
                      (5.2, 7.0), 0.74, None, series=series)


def _legend_outside(fig) -> None:
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is not None:
            assert not leg.get_window_extent(r).overlaps(ax.get_window_extent(r)), ax.get_title()


def _bands(ax) -> list:
    return [p for p in [*ax.collections, *ax.patches] if isinstance(p, (PolyCollection, Polygon, Rectangle))
            and p.get_alpha() is not None]


def test_every_axis_has_a_y_label_and_legends_sit_outside(tmp_path):
    ev = _ev(0)
    for fig in (tip_error_figure(ev, "e", "base"), backbone_figure(ev, "e", "base"), nees_figure(ev, "e"),
                comparison_figure({"ekf": ev, "smoother": _ev(1)}, {}, "t")):
        for ax in fig.axes:
            assert ax.get_ylabel(), ax.get_title()
        assert fig.axes[-1].get_xlabel()
        _legend_outside(fig)
    assert len(plot(ev, tmp_path, "e", "base")) == 3


def test_titles_name_the_frame_and_the_drawn_bands():
    ev = _ev(0)
    tip = tip_error_figure(ev, "e", "world")
    assert "frame 'world'" in tip.axes[0].get_title() and "2-sigma band" in tip.axes[0].get_title()
    assert all(_bands(ax) for ax in tip.axes)
    nees = nees_figure(ev, "e")
    ax = nees.axes[0]
    assert "band of the mean 2.50..3.60" in ax.get_title() and ax.get_ylabel()
    spans = [p for p in _bands(ax)]
    assert spans, "the band the title names is drawn"
    ys = np.concatenate([[p.get_y(), p.get_y() + p.get_height()] if isinstance(p, Rectangle)
                         else np.asarray(p.get_xy() if isinstance(p, Polygon) else p.get_paths()[0].vertices)[:, 1]
                         for p in spans])
    assert ys.min() == pytest.approx(2.5) and ys.max() == pytest.approx(3.6)


def test_backbone_is_drawn_against_arc_length_with_its_band():
    ev = _ev(0)
    fig = backbone_figure(ev, "e", "base")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "arc length along the backbone [m]" and "2-sigma band" in ax.get_title()
    line = next(line for line in ax.get_lines() if line.get_label() == "RMS error")
    np.testing.assert_allclose(line.get_xdata(), ev.series["backbone_arc_m"])
    band = _bands(ax)[0].get_paths()[0].vertices
    assert band[:, 1].max() == pytest.approx(12.0)  # 2 sigma at the tip
    without = backbone_figure(_ev(0, band=False), "e", "base").axes[0]
    assert not _bands(without) and "2-sigma band" not in without.get_title().replace("for the 2-sigma band", "")


def test_methods_get_distinct_okabe_ito_colours():
    names = ["smoother", "ekf", "static", "smoother_tuned", "ekf_tuned"]
    fig = comparison_figure({n: _ev(k) for k, n in enumerate(names)}, {}, "five methods")
    ax = fig.axes[0]
    labelled = [line for line in ax.get_lines() if not line.get_label().startswith("_")]
    colours = [to_hex(line.get_color()).upper() for line in labelled]
    assert len(labelled) == 5 and len(set(colours)) == 5
    assert set(colours) <= {c.upper() for c in OKABE_ITO}
