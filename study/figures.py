"""Figures of the report (PNG, matplotlib's Agg backend; no display needed).

* ``vy_<speed>kmh.png``: true and estimated vy over time, one axis per friction value, all
  estimators on each axis (the reference's Figs. 6-8, one figure per speed);
* ``rmse_by_cell.png``, ``mae_by_cell.png``: grouped bars per cell and estimator (Figs. 9-10);
* ``nrmse_heatmap.png``: normalised RMSE per cell (mu x speed), one panel per estimator.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from study.cache import write_bytes_atomic

DPI = 110
#: Most points drawn per line of a time plot (a 50 s record at 200 Hz has 10,001).
MAX_POINTS = 2500
#: Top of the normalised-RMSE colour scale (1: as large as the signal itself).
NRMSE_SCALE_MAX = 1.0


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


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
    grid = is_grid(result.cells)
    if grid:
        for s in sorted(result.cells["speed_kmh"].unique()):
            out.append(("vy", float(s), f"vy_{s:g}kmh.png",
                        f"True and estimated vy at {s:g} km/h"))
    else:
        for title, cells in record_groups(result.cells):
            out.append(("vy", tuple(cells), f"vy_{_slug(Path(title).stem)}.png",
                        f"True and estimated vy: {title}"))
    if len(result.metrics):
        out += [("rmse", "rmse_vy", "rmse_by_cell.png", "RMSE by cell"),
                ("mae", "mae_vy", "mae_by_cell.png", "MAE by cell")]
        if grid:  # a mu x speed heat map needs the grid
            out.append(("nrmse", "nrmse_vy", "nrmse_heatmap.png", "normalised RMSE"))
    return out


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    _plt().close(fig)
    return write_bytes_atomic(buf.getvalue(), path)


def _colours(names: list[str]) -> dict[str, object]:
    cmap = _plt().get_cmap("tab10")
    return {n: cmap(i % 10) for i, n in enumerate(names)}


def _axis_title(c, speed: float | None) -> str:
    mu = "μ unknown" if not np.isfinite(c["mu"]) else f"μ = {c['mu']:g}"
    if speed is None:
        return f"{c['cell']}: mean {c['speed_kmh']:.1f} km/h, {mu}"
    return f"{c['cell']}: {speed:g} km/h, {mu}"


def vy_over_time(result, speed: float | tuple[str, ...], path: Path) -> Path:
    """True and estimated vy over time: the cells at one grid speed, or the named cells."""
    plt = _plt()
    if isinstance(speed, tuple):
        cells = result.cells[result.cells["cell"].isin(speed)]
        speed = None
    else:
        cells = result.cells[result.cells["speed_kmh"] == speed].sort_values("mu")
    names = [e.name for e in result.estimators]
    colours = _colours(names)
    fig, axes = plt.subplots(len(cells), 1, figsize=(9, 2.3 * len(cells) + 0.6), sharex=True,
                             squeeze=False)
    est = result.estimates
    for ax, (_, c) in zip(axes[:, 0], cells.iterrows(), strict=True):
        truth = result.truth[result.truth["cell"] == c["cell"]]
        # Every k-th sample: a figure line needs no more than MAX_POINTS (faster to draw).
        k = max(1, -(-len(truth) // MAX_POINTS))
        ax.plot(truth["t"].iloc[::k], truth["true_vy"].iloc[::k], color="black", lw=1.6,
                label="truth")
        for n in names:
            e = est[(est["estimator"] == n) & (est["cell"] == c["cell"])]
            if len(e):
                ax.plot(e["t"].iloc[::k], e["vy"].iloc[::k], color=colours[n], lw=0.9, label=n)
        lim = 3.0 * max(float(np.abs(truth["true_vy"]).max()), 0.05)
        lo, hi = ax.get_ylim()
        ax.set_ylim(max(lo, -lim), min(hi, lim))  # a diverging estimate must not hide the rest
        if result.warmup.exclude_s > 0:
            ax.axvspan(truth["t"].iloc[0], truth["t"].iloc[0] + result.warmup.exclude_s,
                       color="0.9", zorder=0)
        ax.set_ylabel("vy [m/s]")
        ax.set_title(_axis_title(c, speed), fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=min(len(names) + 1, 4))
    axes[-1, 0].set_xlabel("t [s]  (grey: warm-up, not scored)")
    fig.tight_layout()
    return _save(fig, path)


def bars(result, metric: str, path: Path) -> Path:
    plt = _plt()
    names = [e.name for e in result.estimators]
    colours = _colours(names)
    cells = (result.cells.sort_values(["speed_kmh", "mu"]) if is_grid(result.cells)
             else result.cells)
    m = result.metrics[result.metrics["metric"] == metric].set_index(["estimator", "cell"])[
        "value"]
    fig, ax = plt.subplots(figsize=(min(14, max(7, 0.35 * len(cells) * max(len(names), 2))),
                                    4))
    width = 0.8 / max(len(names), 1)
    x = np.arange(len(cells))
    vals_all = []
    for i, n in enumerate(names):
        vals = np.array([m.get((n, c), np.nan) for c in cells["cell"]], dtype=float)
        vals_all.append(vals)
        ax.bar(x + (i - (len(names) - 1) / 2) * width, vals, width, color=colours[n], label=n)
    finite = np.concatenate(vals_all)
    finite = finite[np.isfinite(finite) & (finite > 0)]
    if finite.size and finite.max() / finite.min() > 30:
        ax.set_yscale("log")  # the open-loop baseline is orders of magnitude off
    if is_grid(result.cells):
        labels = [f"{s:g} km/h\nμ {u:g}" for s, u in zip(cells["speed_kmh"], cells["mu"],
                                                          strict=True)]
    else:  # records by their own names
        labels = [str(c).replace("/", "/\n") for c in cells["cell"]]
    ax.set_xticks(x, labels, fontsize=7)
    unit = "m/s"
    ax.set_ylabel(f"{metric.split('_')[0].upper()} of vy [{unit}]")
    ax.legend(fontsize=7, ncol=min(len(names), 5))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def heatmap(result, metric: str, path: Path) -> Path:
    plt = _plt()
    names = [e.name for e in result.estimators]
    speeds = sorted(result.cells["speed_kmh"].unique())
    mus = sorted(result.cells["mu"].unique())
    m = result.metrics[result.metrics["metric"] == metric]
    grids = []
    for n in names:
        g = np.full((len(mus), len(speeds)), np.nan)
        for _, r in m[m["estimator"] == n].iterrows():
            g[mus.index(r["mu"]), speeds.index(r["speed_kmh"])] = r["value"]
        grids.append(g)
    # A fixed scale with a meaning: 1 is the error of estimating vy = 0 throughout; worse
    # cells saturate (their numbers are printed).
    vmax = NRMSE_SCALE_MAX
    fig, axes = plt.subplots(1, len(names), figsize=(2.8 * len(names) + 1.2, 3.4),
                             squeeze=False, layout="constrained")
    im = None
    for ax, n, g in zip(axes[0], names, grids, strict=True):
        im = ax.imshow(g, origin="lower", cmap="viridis", vmin=0, vmax=vmax, aspect="auto")
        for i in range(len(mus)):
            for j in range(len(speeds)):
                v = g[i, j]
                ax.text(j, i, "—" if not np.isfinite(v) else f"{v:.2f}", ha="center",
                        va="center", fontsize=7, color="white" if v < 0.6 * vmax else "black")
        ax.set_xticks(range(len(speeds)), [f"{s:g}" for s in speeds])
        ax.set_yticks(range(len(mus)), [f"{u:g}" for u in mus])
        ax.set_xlabel("speed [km/h]")
        ax.set_title(n, fontsize=9)
    axes[0, 0].set_ylabel("μ")
    if im is not None:
        fig.colorbar(im, ax=axes[0].tolist(), shrink=0.85, extend="max",
                     label="RMSE / RMS(true vy)")
    return _save(fig, path)


def draw(kind: str, arg, result, path: Path) -> Path:
    """Draw one figure of :func:`plan` into ``path``."""
    if kind == "vy":
        return vy_over_time(result, arg if isinstance(arg, tuple) else float(arg), path)
    if kind in ("rmse", "mae"):
        return bars(result, str(arg), path)
    if kind == "nrmse":
        return heatmap(result, str(arg), path)
    raise ValueError(f"unknown figure kind {kind!r}")
