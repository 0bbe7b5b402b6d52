"""Figures of the report (PNG, matplotlib's Agg backend; no display needed).

Every figure is a set of small multiples on a shared scale, at most :data:`MAX_WIDTH_PX`
wide, with one fixed colour per estimator (:func:`estimator_colour`) and the truth in black:

* ``nrmse_heatmap.png``: normalised RMSE, one row per estimator (best first), one column per
  cell, one colour scale (the report's first figure);
* ``vy_<speed>kmh.png`` (a record: ``vy_<log>.png``): true and estimated vy over time, one
  row of panels per estimator family (:data:`FAMILIES`), one column per cell, with the
  2 sigma band of every estimator that gives ``vy_var``;
* ``rmse_by_cell.png``, ``mae_by_cell.png``: one panel per cell, one bar per estimator, one
  (log) axis for all panels (the appendix).

A study variant of a registered estimator (``ekf_oracle``) takes its base's colour, dashed (bars
hatched); an unknown plug-in gets a colour derived from its name's SHA-256, the same on every
run and machine.
"""

from __future__ import annotations

import colorsys
import hashlib
import io
import math
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.ticker import NullFormatter

from study.cache import write_bytes_atomic

DPI = 110
#: Widest figure [px]; figure widths in inches are capped at ``MAX_WIDTH_PX / DPI``.
MAX_WIDTH_PX = 1600
MAX_WIDTH_IN = MAX_WIDTH_PX / DPI
#: Most points drawn per line of a time plot (a 50 s record at 200 Hz has 10,001).
MAX_POINTS = 2500
#: Top of the normalised-RMSE colour scale (1: as large as the signal itself).
NRMSE_SCALE_MAX = 1.0
#: The truth's colour in every figure.
TRUTH_COLOUR = "black"
#: Bars per estimator ratio above which the bar axis is logarithmic (the open-loop baseline is
#: orders of magnitude off the filters).
LOG_SCALE_RATIO = 30.0
#: Heat-map columns up to which every value is printed in its cell.
HEATMAP_TEXT_MAX_COLUMNS = 40

#: The registered estimators' colours: fixed, distinct (a test checks their distance).
PALETTE: dict[str, str] = {
    "ekf": "#1f77b4", "ukf": "#17becf", "linear_kf": "#9467bd",
    "luenberger": "#2ca02c", "sliding_mode": "#bcbd22", "kinematic": "#7f7f7f",
    "lstm": "#d62728", "lstm5": "#ff9896", "gru": "#8c564b",
    "ffn": "#ff7f0e", "tdnn": "#1a2a6c", "tcn": "#e377c2", "portable": "#006d5b",
    "hybrid": "#5e3c99", "hybrid_ekf": "#c51b7d", "ekf_mu": "#000080",
}
#: Estimator families: one row of panels each in the time figures, in this order.
FAMILIES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Kalman filters", ("ekf", "ekf_mu", "ukf", "linear_kf")),
    ("observers", ("luenberger", "sliding_mode", "kinematic")),
    ("recurrent nets", ("lstm", "lstm5", "gru")),
    ("window nets", ("ffn", "tdnn", "tcn", "portable")),
    ("hybrids", ("hybrid", "hybrid_ekf")),
)
#: The family of an estimator in none of :data:`FAMILIES` (a plug-in).
OTHER_FAMILY = "other"


def _plt():
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt  # after choosing the backend

    return plt


# --- one colour per estimator ---------------------------------------------------------------
def base_name(name: str) -> str | None:
    """The registered estimator a name is, or is a variant of (``ekf_oracle`` -> ``ekf``)."""
    if name in PALETTE:
        return name
    bases = [b for b in PALETTE if name.startswith(b + "_")]
    return max(bases, key=len) if bases else None


def estimator_colour(name: str) -> str:
    """The colour of an estimator in every figure, as ``#rrggbb``.

    Parameters
    ----------
    name : str
        Estimator name as the report shows it (registered name or study variant label).

    Returns
    -------
    str
        :data:`PALETTE`'s colour of the name or of the registered estimator it is a variant
        of; for any other name a colour derived from the SHA-256 of the name (not Python's
        ``hash``, which changes between processes), so a plug-in keeps its colour everywhere.
    """
    base = base_name(name)
    if base is not None:
        return PALETTE[base]
    h = int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "big") / 2**32
    r, g, b = colorsys.hsv_to_rgb(h, 0.7, 0.75)
    return f"#{round(r * 255):02x}{round(g * 255):02x}{round(b * 255):02x}"


def is_variant(name: str) -> bool:
    """Whether ``name`` is a study variant of a registered estimator (drawn dashed)."""
    base = base_name(name)
    return base is not None and base != name


def line_style(name: str) -> str:
    """Line style of an estimator: solid, dashed for a variant (its base's colour)."""
    return "--" if is_variant(name) else "-"


def family(name: str) -> str:
    """The estimator family of ``name`` (:data:`FAMILIES`), :data:`OTHER_FAMILY` if none."""
    base = base_name(name)
    for fam, members in FAMILIES:
        if base in members:
            return fam
    return OTHER_FAMILY


# --- shared helpers ---------------------------------------------------------------------------
def is_grid(cells) -> bool:
    """Whether the cells form a speed x mu grid (a simulated study) rather than records.

    Logs are records with their own names (``log_file`` in the cells) and often no known
    friction: they are listed by name, never laid out on speed and mu.
    """
    if "log_file" in cells.columns:
        return False
    values = cells[["speed_kmh", "mu"]].to_numpy(dtype=float)
    if not np.isfinite(values).all():
        return False
    return not cells.duplicated(["speed_kmh", "mu"]).any()


def ordered_cells(result):
    """The cells in figure and table order: by speed then mu on a grid, else as run."""
    cells = result.cells
    return cells.sort_values(["speed_kmh", "mu"], kind="stable") if is_grid(cells) else cells


def ranking(result) -> list[str]:
    """Estimator names, lowest mean RMSE of vy over the cells first (failed ones last).

    An estimator that failed in a cell has no mean (NaN) and goes after every ranked one, in
    the study's order; ties keep the study's order too.
    """
    names = [e.name for e in result.estimators]
    m = result.metrics[result.metrics["metric"] == "rmse_vy"]
    means = m.groupby("estimator")["value"].apply(lambda v: float(np.mean(v)))
    key = {n: means.get(n, math.nan) for n in names}
    return sorted(names, key=lambda n: (not np.isfinite(key[n]),
                                        key[n] if np.isfinite(key[n]) else 0.0))


def _slug(text: str) -> str:
    keep = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(text))
    return keep.strip("_.") or "log"


def record_groups(cells) -> list[tuple[str, list[str]]]:
    """(title, cell names) of the time figures of records: one figure per log file."""
    if "log_file" not in cells.columns:
        return [(str(c), [str(c)]) for c in cells["cell"]]
    out: dict[str, list[str]] = {}
    for f, c in zip(cells["log_file"], cells["cell"], strict=True):
        out.setdefault(Path(str(f)).name, []).append(str(c))
    return list(out.items())


def plan(result) -> list[tuple[str, object, str, str]]:
    """``(kind, argument, file name, title)`` of every figure of a result."""
    out = []
    if len(result.metrics):
        out.append(("nrmse", "nrmse_vy", "nrmse_heatmap.png",
                    "Normalised RMSE of vy per cell (1: no better than vy = 0)"))
    if is_grid(result.cells):
        for s in sorted(result.cells["speed_kmh"].unique()):
            out.append(("vy", float(s), f"vy_{s:g}kmh.png",
                        f"True and estimated vy at {s:g} km/h"))
    else:
        for title, cells in record_groups(result.cells):
            out.append(("vy", tuple(cells), f"vy_{_slug(Path(title).stem)}.png",
                        f"True and estimated vy: {title}"))
    if len(result.metrics):
        out += [("rmse", "rmse_vy", "rmse_by_cell.png", "RMSE of vy by cell"),
                ("mae", "mae_vy", "mae_by_cell.png", "MAE of vy by cell")]
    return out


def _figure(plt, width_in: float, height_in: float, nrows: int = 1, ncols: int = 1,
            **kwargs):
    if width_in > MAX_WIDTH_IN + 1e-9:
        raise ValueError(f"figure width: expected <= {MAX_WIDTH_IN:.2f} in "
                         f"({MAX_WIDTH_PX} px at {DPI} dpi), got {width_in:.2f} in")
    return plt.subplots(nrows, ncols, figsize=(width_in, height_in), squeeze=False,
                        layout="constrained", **kwargs)


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    _plt().close(fig)
    return write_bytes_atomic(buf.getvalue(), path)


def _cell_title(c, grid: bool) -> str:
    if grid:
        return f"{c['speed_kmh']:g} km/h, μ {c['mu']:g}"
    mu = "μ unknown" if not np.isfinite(c["mu"]) else f"μ {c['mu']:g}"
    return f"{c['cell']}: mean {c['speed_kmh']:.1f} km/h, {mu}"


# --- the figures ------------------------------------------------------------------------------
def vy_figure(result, which: float | tuple[str, ...]):
    """True and estimated vy over time: rows estimator families, columns cells.

    Parameters
    ----------
    result : StudyResult
    which : float or tuple of str
        A grid speed [km/h] (its cells, by mu), or the names of the cells to show.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _plt()
    grid = not isinstance(which, tuple)
    if grid:
        cells = result.cells[result.cells["speed_kmh"] == which].sort_values("mu")
    else:
        cells = result.cells[result.cells["cell"].isin(which)]
    names = ranking(result)
    order = [f for f, _ in FAMILIES] + [OTHER_FAMILY]
    rows = [(f, [n for n in names if family(n) == f]) for f in order]
    rows = [(f, members) for f, members in rows if members]
    ncols = max(len(cells), 1)
    fig, axes = _figure(plt, min(MAX_WIDTH_IN, 1.0 + 3.3 * ncols), 0.7 + 1.9 * len(rows),
                        len(rows), ncols, sharex="col", sharey="col")
    est = result.estimates
    by_pair = {key: g for key, g in est.groupby(["estimator", "cell"], sort=False)}
    for j, (_, c) in enumerate(cells.iterrows()):
        truth = result.truth[result.truth["cell"] == c["cell"]]
        # Every k-th sample: a figure line needs no more than MAX_POINTS (faster to draw).
        k = max(1, -(-len(truth) // MAX_POINTS))
        tv = truth["true_vy"].to_numpy(dtype=float)
        known = np.isfinite(tv).any()  # a log may have no truth: then the estimates' scale
        lo, hi = (float(np.nanmin(tv)), float(np.nanmax(tv))) if known else (0.0, 0.0)
        pad = max(0.5 * (hi - lo), 0.05)
        t0 = float(truth["t"].iloc[0])
        for i, (fam, members) in enumerate(rows):
            ax = axes[i, j]
            if result.warmup.exclude_s > 0:
                ax.axvspan(t0, t0 + result.warmup.exclude_s, color="0.9", zorder=0)
            for n in members:
                e = by_pair.get((n, c["cell"]))
                if e is None or not len(e):
                    continue
                t, vy = e["t"].to_numpy()[::k], e["vy"].to_numpy()[::k]
                colour = estimator_colour(n)
                if "vy_var" in e.columns:
                    sd = np.sqrt(np.clip(e["vy_var"].to_numpy()[::k], 0.0, None))
                    if np.isfinite(sd).any():
                        ax.fill_between(t, vy - 2 * sd, vy + 2 * sd, color=colour, alpha=0.15,
                                        lw=0)
                ax.plot(t, vy, color=colour, ls=line_style(n), lw=0.9, label=n)
            ax.plot(truth["t"].to_numpy()[::k], tv[::k], color=TRUTH_COLOUR, lw=1.3,
                    label="truth")
            if known:  # a diverging estimate must not hide the rest: the truth's scale
                ax.set_ylim(lo - pad, hi + pad)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
            if i == 0:
                ax.set_title(_cell_title(c, grid), fontsize=9)
            if j == 0:
                ax.set_ylabel(f"{fam}\nvy [m/s]", fontsize=8)
                ax.legend(loc="upper left", fontsize=6, ncol=2, framealpha=0.8)
        axes[-1, j].set_xlabel("t [s]", fontsize=8)
    fig.suptitle("vy: truth black, estimates with their 2σ band where given; grey: warm-up "
                 "(not scored)", fontsize=9)
    return fig


def bars_figure(result, metric: str):
    """One metric per cell: one panel per cell, one bar per estimator, one shared axis."""
    plt = _plt()
    names = ranking(result)
    cells = ordered_cells(result)
    grid = is_grid(result.cells)
    m = result.metrics[result.metrics["metric"] == metric].set_index(["estimator", "cell"])[
        "value"]
    ncols = min(4, max(len(cells), 1))
    nrows = max(1, -(-len(cells) // ncols))
    fig, axes = _figure(plt, min(MAX_WIDTH_IN, 1.6 + 3.2 * ncols),
                        0.6 + (0.5 + 0.16 * len(names)) * nrows, nrows, ncols, sharex=True,
                        sharey=True)
    y = np.arange(len(names))
    every = []
    for ax, (_, c) in zip(axes.flat, cells.iterrows(), strict=False):
        vals = np.array([m.get((n, c["cell"]), np.nan) for n in names], dtype=float)
        every.append(vals)
        ax.barh(y, np.where(np.isfinite(vals), vals, 0.0),
                color=[estimator_colour(n) for n in names],
                hatch=[("///" if is_variant(n) else "") for n in names], edgecolor="white",
                lw=0.3)
        ax.set_title(_cell_title(c, grid), fontsize=8)
        ax.grid(axis="x", alpha=0.3)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(cells):]:
        ax.set_visible(False)
    axes[0, 0].set_yticks(y, names)
    axes[0, 0].invert_yaxis()  # best first, at the top
    vals = np.concatenate(every) if every else np.array([])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if vals.size and vals.max() / vals.min() > LOG_SCALE_RATIO:
        axes[0, 0].set_xscale("log")
    for ax in axes.flat:  # after the scale: a log axis brings its own (large) minor labels
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.tick_params(which="both", labelsize=7)
    for ax in axes[-1]:
        ax.set_xlabel(f"{metric.split('_')[0].upper()} of vy [m/s]", fontsize=8)
    return fig


def heatmap_figure(result, metric: str):
    """A metric as one matrix: rows estimators (best first), columns cells, one colour scale."""
    plt = _plt()
    names = ranking(result)
    cells = ordered_cells(result)
    grid = is_grid(result.cells)
    m = result.metrics[result.metrics["metric"] == metric].set_index(["estimator", "cell"])[
        "value"]
    g = np.array([[m.get((n, c), np.nan) for c in cells["cell"]] for n in names], dtype=float)
    ncols = max(len(cells), 1)
    fig, axes = _figure(plt, min(MAX_WIDTH_IN, 3.4 + 0.62 * ncols), 1.5 + 0.27 * len(names))
    ax = axes[0, 0]
    # A fixed scale with a meaning: 1 is the error of estimating vy = 0 throughout; worse
    # cells saturate (their numbers are printed).
    im = ax.imshow(g, cmap="viridis", vmin=0, vmax=NRMSE_SCALE_MAX, aspect="auto")
    if ncols <= HEATMAP_TEXT_MAX_COLUMNS:
        for i in range(len(names)):
            for j in range(ncols):
                v = g[i, j]
                ax.text(j, i, "—" if not np.isfinite(v) else f"{v:.2f}", ha="center",
                        va="center", fontsize=6.5,
                        color="white" if v < 0.6 * NRMSE_SCALE_MAX else "black")
    if grid:
        labels = [f"{s:g}\n{u:g}" for s, u in zip(cells["speed_kmh"], cells["mu"], strict=True)]
        ax.set_xlabel("speed [km/h] / μ", fontsize=8)
        speeds = cells["speed_kmh"].to_numpy()
        for j in np.flatnonzero(speeds[1:] != speeds[:-1]):
            ax.axvline(j + 0.5, color="white", lw=2)
    else:
        labels = [str(c) for c in cells["cell"]]
    ax.set_xticks(range(ncols), labels, fontsize=7, rotation=0 if grid else 60)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    fig.colorbar(im, ax=ax, shrink=0.8, extend="max", label="RMSE / RMS(true vy)")
    return fig


def draw(kind: str, arg, result, path: Path) -> Path:
    """Draw one figure of :func:`plan` into ``path``."""
    if kind == "vy":
        fig = vy_figure(result, arg if isinstance(arg, tuple) else float(arg))
    elif kind in ("rmse", "mae"):
        fig = bars_figure(result, str(arg))
    elif kind == "nrmse":
        fig = heatmap_figure(result, str(arg))
    else:
        raise ValueError(f"unknown figure kind {kind!r}")
    return _save(fig, path)
