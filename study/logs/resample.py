"""Resampling onto the contract's uniform 200 Hz grid.

Continuous channels are interpolated linearly; the gear is held (zero-order hold: a gear is
never "2.5"). Samples that are not finite are left out before interpolating, so one bad value
costs its interval and not the whole channel. Nothing is extrapolated: grid points outside a
signal's own time range are NaN ("no measurement" to every estimator).

Linear interpolation does not low-pass: a log recorded much faster than 200 Hz keeps its
noise (aliased), which is what an ECU sampling the same bus at 200 Hz would see too.
"""

from __future__ import annotations

import math

import numpy as np

#: Output rate of the data contract [Hz].
RATE_HZ = 200.0
#: Channels held between samples instead of interpolated.
HELD_CHANNELS: frozenset[str] = frozenset({"gear"})


def uniform_grid(t_start: float, t_end: float, rate_hz: float = RATE_HZ) -> np.ndarray:
    """Grid points ``k / rate_hz`` within ``[t_start, t_end]`` [s].

    Points sit on whole multiples of the step, so grids of logs and segments line up; integer
    ``k`` keeps the step exact (no drift from summing 0.005).
    """
    eps = 1e-9
    k0 = math.ceil(t_start * rate_hz - eps)
    k1 = math.floor(t_end * rate_hz + eps)
    return np.arange(k0, k1 + 1, dtype=float) / rate_hz


def monotonic_order(t: np.ndarray) -> np.ndarray:
    """Indices that put ``t`` in increasing order without repeats (first of equal stamps).

    The sort is stable, so of duplicated time stamps the sample logged first is kept.
    """
    order = np.argsort(t, kind="stable")
    ts = t[order]
    keep = np.ones(len(ts), dtype=bool)
    keep[1:] = np.diff(ts) > 0
    return order[keep & np.isfinite(ts)]


def resample(t: np.ndarray, values: np.ndarray, grid: np.ndarray, hold: bool = False
             ) -> np.ndarray:
    """Values at the grid points.

    Parameters
    ----------
    t : ndarray
        Time stamps [s], strictly increasing (see :func:`monotonic_order`).
    values : ndarray
        Samples at ``t`` (SI units); non-finite ones are left out.
    grid : ndarray
        Output time stamps [s].
    hold : bool
        Zero-order hold (for the gear) instead of linear interpolation.

    Returns
    -------
    ndarray
        float64, NaN outside ``[t[0], t[-1]]`` of the finite samples.
    """
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    t, v = t[ok], v[ok]
    if len(t) == 0:
        return np.full(len(grid), np.nan)
    if hold:
        idx = np.searchsorted(t, grid, side="right") - 1
        out = v[np.clip(idx, 0, None)]
        out = np.where((idx >= 0) & (grid <= t[-1]), out, np.nan)
        return out
    return np.interp(grid, t, v, left=np.nan, right=np.nan)
