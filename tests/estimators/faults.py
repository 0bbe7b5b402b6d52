"""Fault injection on a sensor stream (for the robustness tests and the table)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pandas as pd

#: The glitch real loggers write (DESIGN.md: 27,900 deg on 4-10 samples of ~3,000).
GLITCH_RAD = math.radians(27_900.0)


def _at(st: pd.DataFrame, frac: float) -> int:
    return int(frac * len(st))


def steering_glitches(st: pd.DataFrame, n: int = 5, seed: int = 0) -> pd.DataFrame:
    """``n`` samples of 27,900 deg steering-wheel angle at random places."""
    out = st.copy()
    rng = np.random.default_rng(seed)
    idx = rng.choice(np.arange(_at(st, 0.1), _at(st, 0.9)), size=n, replace=False)
    out.loc[out.index[idx], "steering_wheel_angle"] = GLITCH_RAD
    return out


def spikes(st: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Five single-sample spikes each in ay (+-40 m/s^2), yaw rate (+-2 rad/s) and vx (x3)."""
    out = st.copy()
    rng = np.random.default_rng(seed)
    for col, size in (("ay", 40.0), ("yaw_rate", 2.0)):
        idx = rng.choice(np.arange(_at(st, 0.1), _at(st, 0.9)), size=5, replace=False)
        out.loc[out.index[idx], col] += size * rng.choice([-1.0, 1.0], size=5)
    idx = rng.choice(np.arange(_at(st, 0.1), _at(st, 0.9)), size=5, replace=False)
    out.loc[out.index[idx], "vx"] *= 3.0
    return out


def dropouts(st: pd.DataFrame) -> pd.DataFrame:
    """0.5 s without ay, then 0.5 s without yaw rate, then 0.3 s without any channel."""
    out = st.copy()
    n = int(round(0.5 / float(np.median(np.diff(st["t"])))))
    a, b, c = _at(st, 0.3), _at(st, 0.5), _at(st, 0.7)
    out.iloc[a:a + n, out.columns.get_loc("ay")] = np.nan
    out.iloc[b:b + n, out.columns.get_loc("yaw_rate")] = np.nan
    sensors = [col for col in st.columns if col != "t" and not col.startswith("true_")
               and col not in ("mu", "run_id")]
    for col in sensors:
        out.iloc[c:c + int(0.6 * n), out.columns.get_loc(col)] = np.nan
    return out


def stuck(st: pd.DataFrame) -> pd.DataFrame:
    """The yaw-rate channel frozen at its last value for 1 s."""
    out = st.copy()
    n = int(round(1.0 / float(np.median(np.diff(st["t"])))))
    a = _at(st, 0.4)
    col = out.columns.get_loc("yaw_rate")
    out.iloc[a:a + n, col] = out.iloc[a, col]
    return out


def nan_bursts(st: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Bursts of NaN, +inf and -inf (10 samples each) in every sensor channel."""
    out = st.copy()
    rng = np.random.default_rng(seed)
    sensors = [col for col in st.columns if col != "t" and not col.startswith("true_")
               and col not in ("mu", "run_id")]
    for col in sensors:
        for value in (np.nan, np.inf, -np.inf):
            a = int(rng.integers(_at(st, 0.1), _at(st, 0.9)))
            out.iloc[a:a + 10, out.columns.get_loc(col)] = value
    return out


def bias_step(st: pd.DataFrame, ay_m_s2: float = 0.3, yaw_rate_rad_s: float = 0.005
              ) -> pd.DataFrame:
    """From a third of the record on: ay offset (a 1.75 deg bank) and a yaw-rate offset."""
    out = st.copy()
    a = _at(st, 1 / 3)
    out.iloc[a:, out.columns.get_loc("ay")] += ay_m_s2
    out.iloc[a:, out.columns.get_loc("yaw_rate")] += yaw_rate_rad_s
    return out


def standstill_noise(st: pd.DataFrame, rest_s: float = 10.0, seed: int = 0) -> pd.DataFrame:
    """``rest_s`` of rest in front of the record: idle ay (N(0, 4) m/s^2), vx +-0.013 m/s.

    The accelerometer carries an offset of 0.2 m/s^2 more than the record's own, at rest and
    while driving (one sensor, one offset).
    """
    rng = np.random.default_rng(seed)
    dt = float(np.median(np.diff(st["t"])))
    n = int(round(rest_s / dt))
    rest = pd.DataFrame({col: np.repeat(st[col].iloc[:1].to_numpy(), n) for col in st.columns})
    t = np.arange(n) * dt
    rest["t"] = t
    for col in ("ax", "yaw_rate"):
        rest[col] = 0.003 * rng.standard_normal(n)
    rest["ay"] = np.clip(0.2 + 4.0 * rng.standard_normal(n), -15, 15)
    rest["vx"] = 0.013 * np.sin(2 * np.pi * 0.05 * t)
    for col in [c for c in st.columns if c.startswith("wheel_speed")] + ["throttle"]:
        rest[col] = 0.0
    if "steering_wheel_angle" in rest:
        rest["steering_wheel_angle"] = 0.1
    for col in [c for c in st.columns if c.startswith("true_")]:
        rest[col] = 0.0
    later = st.copy()
    later["ay"] = st["ay"] + 0.2
    later["t"] = st["t"] - st["t"].iloc[0] + rest_s
    # The rest ends with a standing start of the record's speed: only the record is scored.
    return pd.concat([rest, later], ignore_index=True)


FAULTS: dict[str, Callable[[pd.DataFrame], pd.DataFrame]] = {
    "steering_glitches": steering_glitches,
    "spikes": spikes,
    "dropouts": dropouts,
    "stuck": stuck,
    "nan_bursts": nan_bursts,
    "bias_step": bias_step,
    "standstill_noise": standstill_noise,
}
