"""Import checks with a policy: physical ranges and rates, unit mix-ups, time-step units.

Each check gives :class:`Finding` records (what, which channel, how many samples, when); the
map's ``[checks]`` table (:class:`CheckPolicy`) says what the import does with each kind:

* ``"mark_missing"``: the samples become "no measurement" (left out and interpolated across,
  as a NaN of the log is) and the report says so; the default for out-of-range and too-fast
  samples, such as a logger writing 27,900 deg of steering on a few samples;
* ``"keep"``: the samples are used as logged, and the report says so;
* ``"refuse"``: the import stops with a one-line error naming the finding; the default for a
  unit mix-up (a whole channel wrong by 3.6, 9.81, 57.3 or 1000), where no sample is right.

Units are found from the data's own consistency, not from magnitudes alone: in cornering the
lateral acceleration equals yaw rate x speed; the speed's slope equals the longitudinal
acceleration; at moderate lateral acceleration the yaw rate is near the kinematic
``vx * steering / (ratio * wheelbase)``. A channel off by a known unit factor moves the
corresponding ratio from 1 to that factor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from study.logs.units import STANDARD_GRAVITY_M_S2
from vehicle.config import ConfigError, param

ACTIONS = ("mark_missing", "keep", "refuse")
#: Unit factors recognised in the consistency ratios, with what they mean.
_DEG = 180.0 / np.pi
#: A ratio within this factor of a known unit factor is taken as that mix-up.
FACTOR_TOLERANCE = 1.35
#: Samples of cornering needed before a consistency ratio is judged.
MIN_SAMPLES = 40
#: Plausible logging time steps in SI [s] (10 kHz to 1 Hz).
TIME_STEP_RANGE_S = (1e-4, 1.0)


def _action(default: str):
    return param("", default=default)


@dataclass(frozen=True, kw_only=True)
class CheckPolicy:
    """The ``[checks]`` table of a channel map: limits and what to do with each finding.

    Parameters
    ----------
    range, rate, units, time_unit : str
        Action (``mark_missing``, ``keep``, ``refuse``) for samples out of range, changing
        faster than possible, a channel in the wrong unit, and a time step implausible for
        the declared time unit.
    max_steering_rate_deg_s : float
        Fastest steering-wheel rate a driver or robot gives [deg/s].
    max_yaw_rate_deg_s : float
        Largest plausible |yaw rate| [deg/s] (143 deg/s = 2.5 rad/s: a spin at best).
    max_ay_g : float
        Largest plausible |ay| [g] (beyond any road tyre).
    """

    range: str = _action("mark_missing")
    rate: str = _action("mark_missing")
    units: str = _action("refuse")
    time_unit: str = _action("refuse")
    max_steering_rate_deg_s: float = param("deg/s", gt=0, le=1e5, default=2000.0)
    max_yaw_rate_deg_s: float = param("deg/s", gt=0, le=1e4, default=143.0)
    max_ay_g: float = param("g", gt=0, le=20, default=2.0)

    def __post_init__(self) -> None:
        for name in ("range", "rate", "units", "time_unit"):
            value = getattr(self, name)
            if value not in ACTIONS:
                raise ConfigError(f"{name}: expected one of {', '.join(ACTIONS)}, got "
                                  f"{value!r}")


@dataclass(frozen=True)
class Finding:
    """One check's result on one channel of one file.

    Attributes
    ----------
    check : str
        ``range``, ``rate``, ``units`` or ``time_unit`` (the policy key).
    channel : str
        Contract channel (``t`` for time).
    count : int
        Samples concerned (all of them for a unit finding).
    times_s : tuple of float
        The first few times concerned [s, log time].
    what : str
        What was found.
    action : str
        What the import did (the policy's action).
    mask : ndarray or None
        The samples concerned (None: the whole channel).
    """

    check: str
    channel: str
    count: int
    times_s: tuple[float, ...]
    what: str
    action: str
    mask: np.ndarray | None = field(default=None, compare=False, repr=False)

    def describe(self) -> str:
        """One line for the report: what, how many, when, and what was done."""
        done = {"mark_missing": "marked as missing (left out, interpolated across)",
                "keep": "kept as logged (policy keep)",
                "refuse": "refused"}[self.action]
        if self.mask is None:  # a whole channel (a unit) or the time base
            return f"{self.what}; {done}"
        when = ""
        if self.times_s:
            shown = ", ".join(f"{t:.3f}" for t in self.times_s)
            more = ", ..." if self.count > len(self.times_s) else ""
            when = f" at t = {shown}{more} s"
        return f"{self.what}: {self.count} sample(s){when}; {done}"

    def as_record(self) -> dict:
        """JSON-able form for the provenance."""
        return {"check": self.check, "channel": self.channel, "count": self.count,
                "times_s": list(self.times_s), "what": self.what, "action": self.action}


def _times(t: np.ndarray, mask: np.ndarray, n: int = 5) -> tuple[float, ...]:
    return tuple(float(x) for x in t[mask][:n])


def range_findings(channel: str, t: np.ndarray, values: np.ndarray, limit: float,
                   unit_label: str, scale: float, policy: CheckPolicy) -> list[Finding]:
    """Samples with ``|value| > limit`` (SI values; ``scale`` converts to ``unit_label``)."""
    bad = np.isfinite(values) & (np.abs(values) > limit)
    if not bad.any():
        return []
    peak = float(np.max(np.abs(values[bad]))) * scale
    return [Finding("range", channel, int(bad.sum()), _times(t, bad),
                    f"|{channel}| up to {peak:.4g} {unit_label}, beyond the limit "
                    f"{limit * scale:.4g} {unit_label}", policy.range, bad)]


#: Half-width of the running median the rate check compares each sample with [samples].
RATE_HALF_WINDOW = 5


def rate_findings(channel: str, t: np.ndarray, values: np.ndarray, limit_per_s: float,
                  unit_label: str, scale: float, policy: CheckPolicy) -> list[Finding]:
    """Samples that leave their neighbourhood faster than ``limit_per_s`` allows.

    Each sample is compared with the running median of the ``2 * RATE_HALF_WINDOW + 1``
    samples around it: a real signal moving at the limit departs from that median by at most
    ``limit_per_s * RATE_HALF_WINDOW`` median steps; a glitch (one sample at 27,900 deg among
    normal ones) departs by far more, while its neighbours (the median is robust) do not.
    """
    from scipy.ndimage import median_filter

    ok = np.isfinite(values)
    idx = np.flatnonzero(ok)
    if len(idx) < 2 * RATE_HALF_WINDOW + 1:
        return []
    v = values[idx]
    dt = float(np.median(np.diff(t[idx])))
    if not dt > 0:
        return []
    med = median_filter(v, size=2 * RATE_HALF_WINDOW + 1, mode="nearest")
    allowed = limit_per_s * RATE_HALF_WINDOW * dt
    far = np.abs(v - med) > allowed
    if not far.any():
        return []
    bad = np.zeros(len(values), dtype=bool)
    bad[idx[far]] = True
    jump = float(np.max(np.abs(v - med)[far])) * scale
    return [Finding("rate", channel, int(bad.sum()), _times(t, bad),
                    f"{channel} departs from its neighbours by up to {jump:.4g} {unit_label} "
                    f"within {RATE_HALF_WINDOW} samples, faster than {limit_per_s * scale:.4g} "
                    f"{unit_label}/s", policy.rate, bad)]


def time_unit_findings(t_si: np.ndarray, declared: str, policy: CheckPolicy) -> list[Finding]:
    """A median time step outside 0.1 ms to 1 s after conversion: the declared unit is off."""
    steps = np.diff(t_si[np.isfinite(t_si)])
    steps = steps[steps > 0]
    if not len(steps):
        return []
    dt = float(np.median(steps))
    lo, hi = TIME_STEP_RANGE_S
    if lo <= dt <= hi:
        return []
    guess = ("ms declared as s" if dt > hi and declared == "s" else
             "s declared as ms" if dt < lo and declared == "ms" else "a wrong time unit")
    return [Finding("time_unit", "t", len(t_si), (), f"median time step {dt:.4g} s with unit "
                    f"{declared!r} ({1 / dt:.4g} Hz): looks like {guess}", policy.time_unit)]


def _ratio(num: np.ndarray, den: np.ndarray, use: np.ndarray) -> float | None:
    use = use & np.isfinite(num) & np.isfinite(den) & (np.abs(den) > 1e-9)
    if np.sum(use) < MIN_SAMPLES:
        return None
    return float(np.median(num[use] / den[use]))


def _match(ratio: float | None, meanings: dict[float, str]) -> str | None:
    if ratio is None or ratio <= 0:
        return None
    for factor, meaning in meanings.items():
        if abs(np.log(ratio / factor)) < np.log(FACTOR_TOLERANCE):
            return meaning
    return None


def unit_findings(cols: dict[str, np.ndarray], ratio_steering: float, wheelbase_m: float,
                  policy: CheckPolicy) -> list[Finding]:
    """Unit mix-ups from the consistency of the channels (resampled, SI, one time grid).

    Parameters
    ----------
    cols : dict
        ``t`` and the contract channels at 200 Hz [SI].
    ratio_steering : float
        The vehicle's steering ratio [1].
    wheelbase_m : float
        The vehicle's wheelbase [m].
    """
    t = cols["t"]
    out: list[Finding] = []
    have = {k for k in ("ay", "yaw_rate", "vx", "ax", "steering_wheel_angle") if k in cols}

    def add(channel: str, what: str) -> None:
        out.append(Finding("units", channel, len(t), (), what, policy.units))

    vx = cols.get("vx")
    g = STANDARD_GRAVITY_M_S2
    # 1. The speed's slope against ax: 3.6 says km/h declared as m/s (ax is rarely wrong
    # by that factor); 1/9.81 says ax in g declared as m/s^2.
    if {"vx", "ax"} <= have:
        dvx = np.gradient(vx, t)
        # Smooth over 0.5 s: a differentiated speed is noisy, a trend is not.
        k = max(1, int(round(0.5 / max(float(np.median(np.diff(t))), 1e-6))))
        kern = np.ones(k) / k
        dvx_s = np.convolve(np.nan_to_num(dvx), kern, mode="same")
        ax_s = np.convolve(np.nan_to_num(cols["ax"]), kern, mode="same")
        use = np.abs(ax_s) > 0.5
        r = _ratio(dvx_s, ax_s, use)
        meaning = _match(r, {3.6: ("vx", "vx in km/h declared as m/s"),
                             1 / 3.6: ("vx", "vx in m/s declared as km/h"),
                             g: ("ax", "ax in g declared as m/s^2"),
                             1 / g: ("ax", "ax in m/s^2 declared as g")})
        if meaning:
            add(meaning[0], f"d(vx)/dt is {r:.3g} x ax (1 expected): {meaning[1]}")
    vx_ok = not any(f.channel == "vx" for f in out)
    # 2. ay against yaw rate x vx in cornering.
    if {"ay", "yaw_rate", "vx"} <= have and vx_ok:
        rv = cols["yaw_rate"] * vx
        use = (np.abs(rv) > 1.0) & (vx > 3.0)
        r = _ratio(cols["ay"], rv, use)
        meaning = _match(r, {1 / g: ("ay", "ay in g declared as m/s^2"),
                             g: ("ay", "ay in m/s^2 declared as g"),
                             1 / _DEG: ("yaw_rate", "yaw rate in deg/s declared as rad/s"),
                             _DEG: ("yaw_rate", "yaw rate in rad/s declared as deg/s"),
                             1 / 3.6: ("vx", "vx in km/h declared as m/s")})
        if meaning:
            add(meaning[0], f"ay is {r:.3g} x yaw rate x vx in cornering (1 expected): "
                            f"{meaning[1]}")
    yaw_ok = not any(f.channel == "yaw_rate" for f in out)
    # 3. Yaw rate against the kinematic yaw rate of the steering at moderate ay.
    if {"steering_wheel_angle", "yaw_rate", "vx"} <= have and vx_ok and yaw_ok:
        kin = vx * cols["steering_wheel_angle"] / (ratio_steering * wheelbase_m)
        ay = cols.get("ay")
        moderate = np.ones(len(t), bool) if ay is None else np.abs(ay) < 4.0
        use = moderate & (vx > 5.0) & (np.abs(cols["yaw_rate"]) > 0.02)
        r = _ratio(cols["yaw_rate"], kin, use)
        meaning = _match(r, {1 / _DEG: ("steering_wheel_angle",
                                        "steering in deg declared as rad"),
                             _DEG: ("steering_wheel_angle",
                                    "steering in rad declared as deg")})
        if meaning:
            add(meaning[0], f"yaw rate is {r:.3g} x the kinematic vx x steering / (ratio x "
                            f"wheelbase) (0.3 to 1.5 expected): {meaning[1]}")
    return out
