"""Plausibility checks on import: findings become warnings that go into the report.

None of them rejects a log: a real log can have a dropped frame or a hard manoeuvre. Each says
what it saw, where, and what the import did, so that a reader of the report can judge.
"""

from __future__ import annotations

import numpy as np

from study.logs.errors import LogWarning
from study.logs.units import STANDARD_GRAVITY_M_S2

#: |ay| above this is beyond any road tyre [m/s^2].
AY_LIMIT_M_S2 = 2.0 * STANDARD_GRAVITY_M_S2
#: Yaw rate above this [rad/s] (143 deg/s) is a spin at best; more likely deg/s read as rad/s.
YAW_RATE_LIMIT_RAD_S = 2.5
#: A time step longer than this many median steps is a gap (unless the map sets max_gap_s).
GAP_FACTOR = 2.5
_DEG_PER_RAD = 180.0 / np.pi


def check_time(file: str, column: str, t: np.ndarray, max_gap_s: float | None
               ) -> list[LogWarning]:
    """Backward and repeated time stamps, and gaps, in a raw time base [s]."""
    out = []
    dt = np.diff(t)
    n_back, n_dup = int(np.sum(dt < 0)), int(np.sum(dt == 0))
    if n_back:
        i = int(np.flatnonzero(dt < 0)[0])
        out.append(LogWarning(file, "t", column,
                              f"time stamps not monotonic: {n_back} step(s) backwards, first "
                              f"at row {i + 1} ({t[i]:.6g} s -> {t[i + 1]:.6g} s); samples "
                              "sorted by time"))
    if n_dup:
        i = int(np.flatnonzero(dt == 0)[0])
        out.append(LogWarning(file, "t", column,
                              f"{n_dup} duplicated time stamp(s), first {t[i]:.6g} s at row "
                              f"{i + 1}; the first sample of each is kept"))
    fwd = np.sort(t[np.isfinite(t)])
    steps = np.diff(fwd)
    steps = steps[steps > 0]
    if len(steps):
        limit = max_gap_s if max_gap_s is not None else GAP_FACTOR * float(np.median(steps))
        big = np.flatnonzero(np.diff(fwd) > limit)
        if len(big):
            j = big[np.argmax(np.diff(fwd)[big])]
            out.append(LogWarning(file, "t", column,
                                  f"{len(big)} gap(s) longer than {limit:.4g} s, the longest "
                                  f"{fwd[j + 1] - fwd[j]:.4g} s at {fwd[j]:.6g} s; "
                                  "interpolated linearly across"))
    return out


def check_finite(file: str, channel: str, column: str, values: np.ndarray) -> list[LogWarning]:
    """Samples that are NaN or infinite (left out: no measurement there)."""
    bad = int(np.sum(~np.isfinite(values)))
    if not bad:
        return []
    return [LogWarning(file, channel, column,
                       f"{bad} of {len(values)} samples not finite; left out (interpolated "
                       "across)")]


def check_ay(file: str, column: str, ay: np.ndarray) -> list[LogWarning]:
    """Lateral acceleration beyond 2 g [m/s^2]: wrong unit or scale, or a sensor fault."""
    finite = ay[np.isfinite(ay)]
    if not len(finite) or np.max(np.abs(finite)) <= AY_LIMIT_M_S2:
        return []
    peak = float(np.max(np.abs(finite)))
    n = int(np.sum(np.abs(finite) > AY_LIMIT_M_S2))
    return [LogWarning(file, "ay", column,
                       f"|ay| up to {peak:.3g} m/s^2 ({peak / STANDARD_GRAVITY_M_S2:.2f} g) in "
                       f"{n} sample(s), beyond 2 g: is the unit right (g vs m/s^2)?")]


def check_yaw_rate(file: str, column: str, declared_unit: str, r: np.ndarray,
                   ay: np.ndarray | None, vx: np.ndarray | None) -> list[LogWarning]:
    """A yaw rate in the wrong unit or with the wrong sign.

    Two tests: the magnitude (no car on a road turns at more than 2.5 rad/s), and, where ay
    and vx are there, the kinematics: in cornering ``r vx ~ ay``, so the median of
    ``r vx / ay`` near 57 says "deg/s declared as rad/s", near 1/57 the reverse, and below 0
    a sign flip missing.

    Parameters
    ----------
    r : ndarray
        Yaw rate after conversion [rad/s].
    ay, vx : ndarray or None
        Lateral acceleration [m/s^2] and speed [m/s] on the same time stamps.
    """
    out = []
    finite = r[np.isfinite(r)]
    peak = float(np.max(np.abs(finite))) if len(finite) else 0.0
    if peak > YAW_RATE_LIMIT_RAD_S:
        out.append(LogWarning(file, "yaw_rate", column,
                              f"|yaw rate| up to {peak:.3g} rad/s ({peak * _DEG_PER_RAD:.0f} "
                              f"deg/s) with unit {declared_unit!r}: looks like deg/s declared "
                              "as rad/s"))
    if ay is None or vx is None:
        return out
    use = np.isfinite(r) & np.isfinite(ay) & np.isfinite(vx) & (np.abs(ay) > 1.0) & (vx > 3.0)
    if np.sum(use) < 20:  # too little cornering to judge
        return out
    ratio = float(np.median(r[use] * vx[use] / ay[use]))
    if ratio > 10.0 and not out:
        out.append(LogWarning(file, "yaw_rate", column,
                              f"yaw rate x vx is {ratio:.0f} x ay in cornering (1 expected) "
                              f"with unit {declared_unit!r}: looks like deg/s declared as "
                              "rad/s"))
    elif 0.0 < ratio < 0.1:
        out.append(LogWarning(file, "yaw_rate", column,
                              f"yaw rate x vx is {ratio:.3g} x ay in cornering (1 expected) "
                              f"with unit {declared_unit!r}: looks like rad/s declared as "
                              "deg/s"))
    elif ratio < 0.0:
        out.append(LogWarning(file, "yaw_rate", column,
                              f"yaw rate and ay have opposite signs in cornering (median "
                              f"r vx / ay = {ratio:.2g}): a sign flip missing in the map?"))
    return out


def check_speed_jumps(file: str, channel: str, column: str, t: np.ndarray, vx: np.ndarray
                      ) -> list[LogWarning]:
    """Speed steps faster than 2 g between samples: a logger reset or a padding row of zeros.

    Parameters
    ----------
    t : ndarray
        Strictly increasing time stamps [s].
    vx : ndarray
        Longitudinal speed [m/s].
    """
    ok = np.isfinite(vx)
    t, vx = t[ok], vx[ok]
    if len(t) < 2:
        return []
    rate = np.abs(np.diff(vx)) / np.diff(t)
    jumps = np.flatnonzero(rate > AY_LIMIT_M_S2)
    if not len(jumps):
        return []
    i = int(jumps[0])
    return [LogWarning(file, channel, column,
                       f"{len(jumps)} step(s) in speed faster than 2 g, first {vx[i]:.4g} -> "
                       f"{vx[i + 1]:.4g} m/s at {t[i]:.6g} to {t[i + 1]:.6g} s: a logger reset or "
                       "a padding row? Leave it out with [[segments]]")]
