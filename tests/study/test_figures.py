"""The report's figures: one colour per estimator everywhere, at most 1600 px wide."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import matplotlib.colors as mcolors
import matplotlib.image as mimage
import numpy as np
import pandas as pd

from estimators.registry import ours
from study import figures
from study.figures import (
    MAX_WIDTH_PX,
    PALETTE,
    TRUTH_COLOUR,
    estimator_colour,
    family,
    line_style,
)

#: The estimators the toolkit registers (issue 20): each has a colour of its own.
REGISTERED = ("kinematic", "ekf", "ukf", "luenberger", "sliding_mode", "linear_kf", "lstm",
              "lstm5", "hybrid", "hybrid_ekf", "ffn", "portable", "tdnn", "gru", "tcn")


def _rgb(colour) -> np.ndarray:
    return np.array(mcolors.to_rgb(colour))


def test_every_registered_estimator_has_its_own_distinct_colour():
    assert set(ours()) <= set(PALETTE)
    names = sorted(set(REGISTERED) | set(ours()))
    for a, b in itertools.combinations(names, 2):
        d = np.linalg.norm(_rgb(estimator_colour(a)) - _rgb(estimator_colour(b)))
        assert d > 0.2, (a, b, d)
    for n in names:  # none looks like the truth
        assert np.linalg.norm(_rgb(estimator_colour(n)) - _rgb(TRUTH_COLOUR)) > 0.2, n
        assert family(n) != figures.OTHER_FAMILY, n


def test_a_variant_takes_its_estimators_colour_dashed_and_a_plugin_a_stable_one():
    assert estimator_colour("ekf_oracle") == estimator_colour("ekf")
    assert estimator_colour("linear_kf_oracle") == estimator_colour("linear_kf")
    assert estimator_colour("hybrid_ekf") != estimator_colour("hybrid")  # registered itself
    assert line_style("ekf_oracle") == "--" and line_style("ekf") == "-"
    assert family("ekf_oracle") == family("ekf")
    plugin = estimator_colour("leaky")
    assert mcolors.is_color_like(plugin) and plugin not in PALETTE.values()
    assert family("leaky") == figures.OTHER_FAMILY
    # The same in another process with another hash seed (not Python's hash()).
    code = "from study.figures import estimator_colour as c; print(c('leaky'))"
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed,
               "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[2]),
                                              os.environ.get("PYTHONPATH", "")])}
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True).stdout.strip()
        assert out == plugin


def _widths(folder: Path) -> dict[str, int]:
    return {p.name: mimage.imread(p).shape[1] for p in sorted(folder.glob("*.png"))}


def test_written_figures_fit_1600_px_and_share_each_estimators_colour(tiny_run):
    result, out, _ = tiny_run
    widths = _widths(out / "figures")
    assert set(widths) >= {"nrmse_heatmap.png", "vy_40kmh.png", "rmse_by_cell.png",
                           "mae_by_cell.png"}
    assert all(w <= MAX_WIDTH_PX for w in widths.values()), widths
    # The same colour for an estimator in the time figure and in the bar figure ...
    vy = figures.vy_figure(result, 40.0)
    lines = {ln.get_label(): mcolors.to_hex(ln.get_color())
             for ax in vy.axes for ln in ax.get_lines()}
    bars = figures.bars_figure(result, "rmse_vy")
    ax = bars.axes[0]
    names = [t.get_text() for t in ax.get_yticklabels()]
    faces = [mcolors.to_hex(p.get_facecolor()) for p in ax.patches]
    for n in ("ekf", "kinematic"):
        assert lines[n] == faces[names.index(n)] == estimator_colour(n)
    assert lines["truth"] == mcolors.to_hex(TRUTH_COLOUR)
    # ... and in the written PNG: the EKF's bars are drawn in its colour.
    img = mimage.imread(out / "figures" / "rmse_by_cell.png")[..., :3]
    ekf = np.round(_rgb(estimator_colour("ekf")) * 255)
    assert (np.abs(np.round(img * 255) - ekf).max(axis=-1) == 0).sum() > 100


def test_a_large_grid_still_fits_the_width():
    """25 estimators on 48 cells: the heat map and the bars stay <= 1600 px wide."""
    speeds, mus = np.arange(20.0, 140.0, 10.0), [0.3, 0.5, 0.8, 1.0]
    cells = pd.DataFrame([(f"v{s:g}_mu{m:g}", s, m) for s in speeds for m in mus],
                         columns=["cell", "speed_kmh", "mu"])
    names = [*REGISTERED, *(f"plug{i}" for i in range(10))]
    rng = np.random.default_rng(0)
    metrics = pd.DataFrame([(n, c, s, m, metric, rng.uniform(0.01, 2.0))
                            for n in names for c, s, m in cells.itertuples(index=False)
                            for metric in ("rmse_vy", "nrmse_vy")],
                           columns=["estimator", "cell", "speed_kmh", "mu", "metric", "value"])
    result = SimpleNamespace(cells=cells, metrics=metrics,
                             estimators=[SimpleNamespace(name=n) for n in names])
    for fig in (figures.heatmap_figure(result, "nrmse_vy"),
                figures.bars_figure(result, "rmse_vy")):
        assert fig.get_size_inches()[0] * figures.DPI <= MAX_WIDTH_PX
