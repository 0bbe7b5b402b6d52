"""Resampling onto the contract's uniform 200 Hz grid.

Continuous channels are interpolated linearly; the gear is held (zero-order hold: a gear is
never "2.5"). Samples that are not finite are left out before interpolating, so one bad value
costs its interval and not the whole channel. Nothing is extrapolated: grid points outside a
signal's own time range are NaN ("no measurement" to every estimator).

Linear interpolation does not low-pass, so a log recorded faster than 200 Hz is first
low-passed by :func:`anti_alias` (zero-phase Butterworth below the grid's Nyquist frequency):
without it, content above 100 Hz (engine vibration on an accelerometer logged at 1 kHz) folds
into the band the estimators use.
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


#: Anti-alias cut-off as a fraction of the output Nyquist frequency (100 Hz at 200 Hz).
CUTOFF_FRACTION = 0.8
#: Butterworth order of the anti-alias filter (applied forwards and backwards).
FILTER_ORDER = 4
#: A log is "faster than the grid" above this multiple of the output rate.
FASTER_FACTOR = 1.1


def anti_alias(t: np.ndarray, values: np.ndarray, rate_hz: float = RATE_HZ) -> np.ndarray:
    """Low-pass ``values`` below the output Nyquist frequency if they are sampled faster.

    Parameters
    ----------
    t : ndarray
        Strictly increasing time stamps [s].
    values : ndarray
        Samples at ``t``; non-finite ones stay non-finite (they are bridged linearly for the
        filter only).
    rate_hz : float
        Output rate [Hz]; the cut-off is ``CUTOFF_FRACTION * rate_hz / 2``.

    Returns
    -------
    ndarray
        ``values`` unchanged if the log is not faster than ``FASTER_FACTOR * rate_hz`` (or too
        short to filter), else zero-phase filtered (Butterworth, order
        :data:`FILTER_ORDER`, forwards and backwards: no delay) at the log's median rate.
    """
    from scipy.signal import butter, sosfiltfilt

    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    if ok.sum() < 2:
        return v
    steps = np.diff(t)
    steps = steps[steps > 0]
    if not len(steps):
        return v
    fs = 1.0 / float(np.median(steps))
    if fs <= FASTER_FACTOR * rate_hz:
        return v
    sos = butter(FILTER_ORDER, CUTOFF_FRACTION * rate_hz / 2.0, fs=fs, output="sos")
    bridged = np.interp(t, t[ok], v[ok])  # the filter needs every sample; NaNs come back
    if len(bridged) <= 3 * (2 * len(sos) + 1):  # sosfiltfilt's default padding
        return v
    out = sosfiltfilt(sos, bridged)
    out[~ok] = np.nan
    return out
