"""Figures of the limit of adhesion (issue 18), one per *limit record*.

A limit record is a cell whose true tyre utilisation exceeds
:data:`study.metrics.HIGH_UTILISATION` on at least one scored sample. Its figure
(``limit_<cell>.png``, at most :data:`MAX_WIDTH_PX` wide) has one axis per estimator that gives
``vy_var``: the true vy (black) and the estimate with its 2-sigma band; and, where an
estimator gives ``mu``, an axis of the true friction (black) and every mu-hat (with its
2-sigma band where ``mu_var`` is given), the highly utilised samples shaded.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from study.atomic import write_bytes_atomic
from study.metrics import HIGH_UTILISATION

DPI = 110
#: Width limit of a report figure [px].
MAX_WIDTH_PX = 1600
WIDTH_IN = 13.0  # 1430 px at DPI
#: Most points drawn per line (a 20 s record at 200 Hz has 4,001).
MAX_POINTS = 2500


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _colours(names: list[str]) -> dict[str, object]:
    cmap = _plt().get_cmap("tab10")
    return {n: cmap(i % 10) for i, n in enumerate(names)}


def _slug(text: str) -> str:
    keep = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(text))
    return keep.strip("_.") or "cell"


def _scored(result, truth):
    """Mask of the truth rows the metrics score (warm-up and speed gate)."""
    t = truth["t"].to_numpy(dtype=float)
    keep = t - t[0] >= result.warmup.exclude_s - 1e-9
    speed = np.abs(truth["speed"].to_numpy(dtype=float)) if "speed" in truth else None
    if speed is not None and result.scoring.min_speed_m_s > 0:
        keep &= speed >= result.scoring.min_speed_m_s
    return keep


def limit_cells(result) -> list[str]:
    """Cells with a scored sample of true tyre utilisation above the threshold."""
    if "utilisation" not in result.truth.columns:
        return []
    out = []
    for cell in result.cells["cell"]:
        truth = result.truth[result.truth["cell"] == cell]
        if not len(truth):
            continue
        u = truth["utilisation"].to_numpy(dtype=float)[_scored(result, truth)]
        if np.any(u > HIGH_UTILISATION):
            out.append(str(cell))
    return out


def _band_estimators(result, column: str) -> list[str]:
    est = result.estimates
    if column not in est.columns:
        return []
    have = est.loc[est[column].notna(), "estimator"].unique()
    return [e.name for e in result.estimators if e.name in set(have)]


def plan(result) -> list[tuple[str, str]]:
    """``(cell, file name)`` of every limit figure of a result (none without an estimator
    that gives ``vy_var`` or ``mu``)."""
    if not (_band_estimators(result, "vy_var") or _band_estimators(result, "mu")):
        return []
    return [(c, f"limit_{_slug(c)}.png") for c in limit_cells(result)]


def draw(result, cell: str, path: Path) -> Path:
    """The limit figure of one cell into ``path`` (PNG)."""
    plt = _plt()
    names = [e.name for e in result.estimators]
    colours = _colours(names)
    with_var = _band_estimators(result, "vy_var")
    with_mu = _band_estimators(result, "mu")
    truth = result.truth[result.truth["cell"] == cell]
    est = result.estimates[result.estimates["cell"] == cell]
    k = max(1, -(-len(truth) // MAX_POINTS))
    t = truth["t"].to_numpy(dtype=float)
    high = truth["utilisation"].to_numpy(dtype=float) > HIGH_UTILISATION
    n_axes = len(with_var) + (1 if with_mu else 0)
    fig, axes = plt.subplots(n_axes, 1, figsize=(WIDTH_IN, 1.9 * n_axes + 0.8), sharex=True,
                             squeeze=False)
    true_vy = truth["true_vy"].to_numpy(dtype=float)
    lim = 3.0 * max(float(np.nanmax(np.abs(true_vy))), 0.05)

    def shade(ax) -> None:
        # Highly utilised samples: where mu is observable and scored.
        ax.fill_between(t[::k], 0, 1, where=high[::k], transform=ax.get_xaxis_transform(),
                        color="0.92", zorder=0, lw=0)

    for ax, n in zip(axes[: len(with_var), 0], with_var, strict=True):
        e = est[est["estimator"] == n]
        shade(ax)
        ax.plot(t[::k], true_vy[::k], color="black", lw=1.4, label="truth")
        if len(e):
            te = e["t"].to_numpy(dtype=float)[::k]
            vy = e["vy"].to_numpy(dtype=float)[::k]
            sd = np.sqrt(np.clip(e["vy_var"].to_numpy(dtype=float)[::k], 0, None))
            ax.fill_between(te, vy - 2 * sd, vy + 2 * sd, color=colours[n], alpha=0.25, lw=0,
                            label=f"{n} ± 2σ")
            ax.plot(te, vy, color=colours[n], lw=0.9, label=n)
        ax.set_ylim(-lim, lim)  # a diverging estimate must not hide the truth
        ax.set_ylabel("vy [m/s]")
        ax.legend(loc="upper right", fontsize=7, ncol=3)
        ax.grid(alpha=0.3)
    if with_mu:
        ax = axes[-1, 0]
        shade(ax)
        ax.plot(t[::k], truth["mu"].to_numpy(dtype=float)[::k], color="black", lw=1.4,
                label="true μ")
        for n in with_mu:
            e = est[est["estimator"] == n]
            if not len(e):
                continue
            te = e["t"].to_numpy(dtype=float)[::k]
            mu = e["mu"].to_numpy(dtype=float)[::k]
            if "mu_var" in e.columns and e["mu_var"].notna().any():
                sd = np.sqrt(np.clip(e["mu_var"].to_numpy(dtype=float)[::k], 0, None))
                ax.fill_between(te, mu - 2 * sd, mu + 2 * sd, color=colours[n], alpha=0.25,
                                lw=0)
            ax.plot(te, mu, color=colours[n], lw=0.9, label=f"μ̂ {n}")
        ax.set_ylim(0, 1.6)
        ax.set_ylabel("μ [1]")
        ax.legend(loc="upper right", fontsize=7, ncol=4)
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"{cell}: grey where the true tyre utilisation > {HIGH_UTILISATION:g}",
                         fontsize=9)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    plt.close(fig)
    return write_bytes_atomic(buf.getvalue(), path)
