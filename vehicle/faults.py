"""Sensor faults: seeded layers applied to the ECU's 200 Hz sensor channels.

A :class:`vehicle.sensors.SensorSpec` may list faults (``[[faults]]`` tables in its TOML, each
with a ``kind``, see :data:`FAULT_KINDS`); :func:`vehicle.sensors.measure` applies them in list
order to its output, after the CAN model. With no faults the output is untouched, bit for bit.

Missing data is NaN (dropouts, frame loss): consumers must treat NaN as "no measurement".

Reproducibility: fault ``k`` of run ``i`` draws only from ``SeedSequence(seeds[i],
spawn_key=(FAULT_SPAWN_BASE + k,))``, a sub-stream disjoint from the CAN model's (which use
keys ``0 .. len(SENSOR_NAMES) - 1``), so a run's faults are the same alone or in any batch.

The catalogue (what each fault models, default sizes, TOML examples) is ``docs/faults.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vehicle.channels import SENSOR_NAMES, WHEEL_SPEED_NAMES
from vehicle.config import ConfigError, check_range, from_mapping, param

#: First SeedSequence spawn key of the fault sub-streams (see the module docstring).
FAULT_SPAWN_BASE = 1000
#: Gravity (m/s^2) for the IMU roll misalignment.
GRAVITY_M_S2 = 9.81
ALL_CHANNELS = "all"


def _check_fields(obj: Any, prefix: str = "") -> None:
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.metadata.get("unit") is None or isinstance(value, str) or value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{prefix}{f.name}: expected a number, got {value!r}")
        check_range(f"{prefix}{f.name}", float(value), f.metadata)


def _check_channel(name: str, allowed: Sequence[str], prefix: str = "") -> None:
    if name not in allowed:
        raise ConfigError(f"{prefix}channel: expected one of {', '.join(allowed)}, got {name!r}")


#: Largest fault value, step or drift in a channel's SI unit: the biggest glitch seen on a
#: real log is a 27,900 deg steering reading (487 rad) and engine speeds run to 1,000 rad/s;
#: beyond 1e4 a value is a slip of digits, not a fault.
FAULT_VALUE_MAX = 1e4


@dataclass(frozen=True, kw_only=True)
class _Fault:
    #: The TOML ``kind``; a field so that :func:`vehicle.config.to_mapping` (and every cache
    #: key built from it) tells kinds with the same fields apart.
    kind: str = ""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, prefix: str = "") -> None:
        expected = _KIND_OF.get(type(self).__name__)
        if self.kind != expected:
            raise ConfigError(f"{prefix}kind: expected {expected!r} for {type(self).__name__}, "
                              f"got {self.kind!r}")
        _check_fields(self, prefix)


@dataclass(frozen=True, kw_only=True)
class _Events(_Fault):
    """Faults that occur as events: a Poisson process of ``rate_per_s`` per record second,
    each lasting a whole number of output samples drawn uniformly in
    ``min_samples .. max_samples``."""

    channel: str
    # At most one event per 10 ms sample on average: a denser "event" is noise, and 1e9 would
    # ask for tens of GiB of event times.
    rate_per_s: float = param("1/s", ge=0, le=100.0, default=0.01, doc="events per second")
    min_samples: int = param("samples", ge=1, le=200_000, default=1)
    max_samples: int = param("samples", ge=1, le=200_000, default=1)

    def validate(self, prefix: str = "") -> None:
        super().validate(prefix)
        if self.max_samples < self.min_samples:
            raise ConfigError(f"{prefix}max_samples: expected >= min_samples = "
                              f"{self.min_samples}, got {self.max_samples}")


@dataclass(frozen=True, kw_only=True)
class Spike(_Events):
    """Glitches: samples replaced by a fixed value (a logger's 27,900 deg steering) or offset
    by a random size (normal, std ``size``) with a random sign."""

    kind: str = "spike"

    fixed_value: float | None = param("channel SI unit", ge=-FAULT_VALUE_MAX, le=FAULT_VALUE_MAX,
                                      default=None,
                                      doc="value written on the glitch samples")
    size: float = param("channel SI unit", ge=0, le=FAULT_VALUE_MAX, default=0.0,
                        doc="std of a random spike")

    def validate(self, prefix: str = "") -> None:
        super().validate(prefix)
        _check_channel(self.channel, SENSOR_NAMES, prefix)
        if self.fixed_value is not None and not math.isfinite(self.fixed_value):
            raise ConfigError(f"{prefix}fixed_value: expected a finite number, got "
                              f"{self.fixed_value}")
        if self.fixed_value is None and self.size <= 0:
            raise ConfigError(f"{prefix}size: expected > 0 when no fixed_value is given, got "
                              f"{self.size}")


@dataclass(frozen=True, kw_only=True)
class Dropout(_Events):
    """Missing samples (NaN) on one channel, or on every channel at once (``channel = "all"``:
    a lost CAN frame or logger buffer)."""

    kind: str = "dropout"

    def validate(self, prefix: str = "") -> None:
        super().validate(prefix)
        _check_channel(self.channel, (ALL_CHANNELS, *SENSOR_NAMES), prefix)


@dataclass(frozen=True, kw_only=True)
class Stuck(_Events):
    """The channel repeats the value it had when the event began (a frozen message counter)."""

    kind: str = "stuck"

    def validate(self, prefix: str = "") -> None:
        super().validate(prefix)
        _check_channel(self.channel, SENSOR_NAMES, prefix)


IMU_CHANNELS = ("ax", "ay", "yaw_rate")


@dataclass(frozen=True, kw_only=True)
class Offset(_Fault):
    """An IMU offset step and drift: from ``step_time_s`` (None: uniform over the record)
    the channel reads ``step`` more, plus ``drift_per_s`` times the time since the record's
    start (thermal drift)."""

    kind: str = "offset"

    channel: str
    step: float = param("channel SI unit", ge=-FAULT_VALUE_MAX, le=FAULT_VALUE_MAX, default=0.0,
                        doc="offset step size")
    step_time_s: float | None = param("s", ge=0, le=1e4, default=None, doc="time of the step")
    drift_per_s: float = param("channel SI unit / s", ge=-FAULT_VALUE_MAX, le=FAULT_VALUE_MAX,
                               default=0.0, doc="linear drift")

    def validate(self, prefix: str = "") -> None:
        super().validate(prefix)
        _check_channel(self.channel, IMU_CHANNELS, prefix)


@dataclass(frozen=True, kw_only=True)
class Misalignment(_Fault):
    """The IMU mounted turned by ``yaw_rad`` about its vertical axis (ax and ay mix) and
    tilted by ``roll_rad`` about its longitudinal axis (gravity enters ay: ``g sin(roll)``)."""

    kind: str = "misalignment"

    yaw_rad: float = param("rad", ge=-0.5, le=0.5, default=0.0)
    roll_rad: float = param("rad", ge=-0.5, le=0.5, default=0.0)


@dataclass(frozen=True, kw_only=True)
class IdleVibration(_Fault):
    """Engine vibration at rest on an accelerometer: white noise of std ``std`` clipped at
    ``peak`` while the measured ``vx`` is below ``rest_speed_m_s``."""

    kind: str = "idle_vibration"

    channel: str = "ay"
    std: float = param("m/s^2", gt=0, le=50, default=4.0)
    peak: float = param("m/s^2", gt=0, le=200, default=15.0)
    rest_speed_m_s: float = param("m/s", gt=0, le=10, default=0.1)

    def validate(self, prefix: str = "") -> None:
        super().validate(prefix)
        _check_channel(self.channel, ("ax", "ay"), prefix)


@dataclass(frozen=True, kw_only=True)
class DrivingVibration(_Fault):
    """Vibration on an unfiltered accelerometer at every speed: heavy-tailed white noise.

    Each sample gets ``clip(s z, -peak, peak)`` with ``z`` a normal scale mixture: with
    probability ``burst_fraction`` from N(0, ``burst_scale``^2), else from N(0, 1); ``s`` makes
    the unclipped noise's standard deviation ``std``. The clip lowers the measured standard
    deviation a little (defaults: 3.91 instead of 4.00 m/s^2, see
    :func:`driving_vibration_std`).

    Why this model (DESIGN.md, "What real driving does"): one research logger reads ay with
    sigma about 4 m/s^2 at rest *and* while driving, so the noise does not follow the speed (unlike
    :class:`IdleVibration`, which is gated at rest); its RMS on a 0.9 g handling drive is
    7-10 m/s^2, what a 0.9 g manoeuvre signal plus an independent 4 m/s^2 noise gives
    (sqrt(5^2 + 4^2) to sqrt(9^2 + 4^2) for a signal RMS of 5 to 9 m/s^2); and it peaks at
    15 m/s^2 at rest and 19.6 m/s^2 driving, 15 above a signal near 5 m/s^2. A single normal law
    of sigma 4 reaches 15 (3.75 sigma) only once in ~5,600 samples, so a 10 s record would
    rarely show the peaks the logs show in every run; engine and driveline vibration is the
    normal core, and road impacts (joints, kerbs, rough asphalt on a handling track) are short
    bursts several times larger: a scale mixture, white (one draw per 200 Hz sample, as the
    unfiltered logger's samples are uncorrelated at that rate). With the defaults 0.36 % of
    the samples reach the ``peak`` clip (the sensor's range in the log), about 7 in a
    10 s record.
    """

    kind: str = "driving_vibration"

    channel: str = "ay"
    std: float = param("m/s^2", gt=0, le=50, default=4.0,
                       doc="standard deviation of the unclipped noise")
    peak: float = param("m/s^2", gt=0, le=200, default=15.0, doc="clip (sensor range)")
    burst_fraction: float = param("1", ge=0, lt=1, default=0.02,
                                  doc="share of samples drawn from the burst component")
    burst_scale: float = param("1", ge=1, le=100, default=3.0,
                               doc="burst standard deviation / core standard deviation")

    def validate(self, prefix: str = "") -> None:
        super().validate(prefix)
        _check_channel(self.channel, ("ax", "ay"), prefix)

    @property
    def core_std(self) -> float:
        """Standard deviation of the core component [m/s^2] (the bursts' is this times
        ``burst_scale``)."""
        p, k = self.burst_fraction, self.burst_scale
        return self.std / math.sqrt(1.0 - p + p * k * k)

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` samples of the noise [m/s^2] from ``rng``."""
        z = rng.standard_normal(n)
        burst = rng.random(n) < self.burst_fraction
        scale = np.where(burst, self.burst_scale * self.core_std, self.core_std)
        return np.clip(scale * z, -self.peak, self.peak)


def driving_vibration_std(f: DrivingVibration) -> float:
    """Standard deviation [m/s^2] of :class:`DrivingVibration`'s noise after the clip.

    For ``X ~ N(0, s^2)`` clipped at ``c`` (``a = c / s``):
    ``E[clip(X)^2] = s^2 (2 Phi(a) - 1 - 2 a phi(a)) + 2 c^2 (1 - Phi(a))``; the mixture's is the
    weighted sum over its two components.
    """
    def second_moment(s: float, c: float) -> float:
        a = c / s
        phi = math.exp(-0.5 * a * a) / math.sqrt(2.0 * math.pi)
        cdf = 0.5 * (1.0 + math.erf(a / math.sqrt(2.0)))
        return s * s * (2.0 * cdf - 1.0 - 2.0 * a * phi) + 2.0 * c * c * (1.0 - cdf)

    p, s = f.burst_fraction, f.core_std
    return math.sqrt((1.0 - p) * second_moment(s, f.peak)
                     + p * second_moment(f.burst_scale * s, f.peak))


@dataclass(frozen=True, kw_only=True)
class VxWander(_Fault):
    """The ESP's speed wanders about zero at rest: a smooth random signal (noise through two
    first-order low-passes at ``corner_hz``) scaled so its largest excursion in the record is
    ``amplitude_m_s``, added while the measured ``vx`` is below ``rest_speed_m_s``."""

    kind: str = "vx_wander"

    amplitude_m_s: float = param("m/s", gt=0, le=10, default=0.013)
    corner_hz: float = param("Hz", gt=0, le=50, default=0.5)
    rest_speed_m_s: float = param("m/s", gt=0, le=10, default=0.1)


@dataclass(frozen=True, kw_only=True)
class WheelSpeedQuantisation(_Fault):
    """Wheel speeds from counting tone-wheel teeth in a window: below ``below_speed_m_s``
    (ground speed) the reading is a multiple of one tooth per window, ``2 pi / (teeth
    window_s)`` rad/s, rounded down (a partial tooth is not counted)."""

    kind: str = "wheel_speed_quantisation"

    teeth: int = param("1", ge=1, le=1000, default=48)
    window_s: float = param("s", gt=0, le=10, default=0.1)
    below_speed_m_s: float = param("m/s", gt=0, le=50, default=3.0)
    wheel_radius_m: float = param("m", gt=0, le=1.0, default=0.31)

    @property
    def step_rad_s(self) -> float:
        return 2.0 * math.pi / (self.teeth * self.window_s)


_KIND_OF = {"Spike": "spike", "Dropout": "dropout", "Stuck": "stuck", "Offset": "offset",
            "Misalignment": "misalignment", "IdleVibration": "idle_vibration",
            "DrivingVibration": "driving_vibration", "VxWander": "vx_wander",
            "WheelSpeedQuantisation": "wheel_speed_quantisation"}
FAULT_KINDS: dict[str, type[_Fault]] = {
    "spike": Spike,
    "dropout": Dropout,
    "stuck": Stuck,
    "offset": Offset,
    "misalignment": Misalignment,
    "idle_vibration": IdleVibration,
    "driving_vibration": DrivingVibration,
    "vx_wander": VxWander,
    "wheel_speed_quantisation": WheelSpeedQuantisation,
}
Fault = Spike | Dropout | Stuck | Offset | Misalignment | IdleVibration | DrivingVibration | \
    VxWander | WheelSpeedQuantisation


def fault_kind(fault: _Fault) -> str:
    """The TOML ``kind`` of a fault object."""
    if type(fault) not in FAULT_KINDS.values():
        raise TypeError(f"not a fault: {fault!r}")
    return fault.kind


def fault_from_mapping(data: Mapping[str, Any], path: str = "faults[0]") -> _Fault:
    """Build one fault from a ``[[faults]]`` table (``kind`` selects the type)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a table, got {data!r}")
    kind = data.get("kind")
    if kind not in FAULT_KINDS:
        raise ConfigError(f"{path}.kind: expected one of {', '.join(FAULT_KINDS)}, got {kind!r}")
    try:
        return from_mapping(FAULT_KINDS[kind], data, _path=path)
    except ConfigError as exc:
        msg = str(exc)
        # Cross-field checks run in __post_init__, before from_mapping can prefix the path.
        raise ConfigError(msg if msg.startswith(path) else f"{path}.{msg}") from None


def fault_to_mapping(fault: _Fault) -> dict[str, Any]:
    """Inverse of :func:`fault_from_mapping` (``None`` fields left out, as TOML has no null)."""
    return {f.name: getattr(fault, f.name) for f in dataclasses.fields(fault)
            if getattr(fault, f.name) is not None}


# ---------------------------------------------------------------------------------------------
# Application
# ---------------------------------------------------------------------------------------------


def _rng(seed: int, k: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(
        np.random.SeedSequence(int(seed), spawn_key=(FAULT_SPAWN_BASE + k,))))


def _event_mask(rng: np.random.Generator, f: _Events, n_out: int, duration_s: float,
                ) -> tuple[np.ndarray, np.ndarray]:
    """(mask of affected samples, start index of the event covering each) for one run."""
    n_ev = rng.poisson(f.rate_per_s * duration_s)
    starts = np.sort(rng.integers(0, n_out, n_ev))
    lengths = rng.integers(f.min_samples, f.max_samples + 1, n_ev)
    mask = np.zeros(n_out, dtype=bool)
    onset = np.full(n_out, -1, dtype=np.intp)
    for s, length in zip(starts, lengths, strict=True):
        mask[s:s + length] = True
        onset[s:s + length] = s
    return mask, onset


def apply_faults(
    t: np.ndarray,
    channels: Mapping[str, np.ndarray],
    faults: Sequence[_Fault],
    seeds: Sequence[int],
) -> dict[str, np.ndarray]:
    """Apply ``faults`` in order to 200 Hz sensor channels; returns new arrays.

    Parameters
    ----------
    t : ndarray, shape (n_out,)
        Output times (s), uniform.
    channels : mapping of str to ndarray, each (n_runs, n_out)
        The sensor channels of :data:`vehicle.channels.SENSOR_NAMES`, SI units.
    faults : sequence of faults
        See :data:`FAULT_KINDS`.
    seeds : sequence of int
        One per run; fault ``k`` of run ``i`` draws from ``seeds[i]`` only.
    """
    out = {k: np.array(v, dtype=float, copy=True) for k, v in channels.items()}
    if not faults:
        return out
    n_runs, n_out = out[SENSOR_NAMES[0]].shape
    duration = float(t[-1] - t[0]) + (float(t[1] - t[0]) if t.size > 1 else 0.0)
    for k, f in enumerate(faults):
        rngs = [_rng(s, k) for s in seeds]
        if isinstance(f, _Events):
            names = SENSOR_NAMES if f.channel == ALL_CHANNELS else (f.channel,)
            for i, rng in enumerate(rngs):
                mask, onset = _event_mask(rng, f, n_out, duration)
                if not mask.any():
                    continue
                if isinstance(f, Spike):
                    x = out[f.channel][i]
                    if f.fixed_value is not None:
                        x[mask] = f.fixed_value
                    else:
                        # One size per event (the spike moves its samples together).
                        starts = np.unique(onset[mask])
                        sizes = f.size * rng.standard_normal(starts.size)
                        x[mask] += sizes[np.searchsorted(starts, onset[mask])]
                elif isinstance(f, Dropout):
                    for name in names:
                        out[name][i][mask] = np.nan
                else:  # Stuck
                    x = out[f.channel][i]
                    x[mask] = x[onset[mask]]
        elif isinstance(f, Offset):
            x = out[f.channel]
            for i, rng in enumerate(rngs):
                t_step = (f.step_time_s if f.step_time_s is not None
                          else t[0] + rng.random() * duration)
                x[i] += np.where(t >= t_step, f.step, 0.0) + f.drift_per_s * (t - t[0])
        elif isinstance(f, Misalignment):
            ax, ay = out["ax"], out["ay"]
            c, s = math.cos(f.yaw_rad), math.sin(f.yaw_rad)
            new_ax = c * ax + s * ay
            new_ay = -s * ax + c * ay
            out["ax"] = new_ax
            out["ay"] = math.cos(f.roll_rad) * new_ay + GRAVITY_M_S2 * math.sin(f.roll_rad)
        elif isinstance(f, IdleVibration):
            rest = np.abs(out["vx"]) < f.rest_speed_m_s  # NaN (missing) counts as moving
            for i, rng in enumerate(rngs):
                z = np.clip(f.std * rng.standard_normal(n_out), -f.peak, f.peak)
                out[f.channel][i] += np.where(rest[i], z, 0.0)
        elif isinstance(f, DrivingVibration):
            for i, rng in enumerate(rngs):  # at every speed: no gate
                out[f.channel][i] += f.draw(rng, n_out)
        elif isinstance(f, VxWander):
            rest = np.abs(out["vx"]) < f.rest_speed_m_s
            dt = float(t[1] - t[0])
            a = math.exp(-2.0 * math.pi * f.corner_hz * dt)
            for i, rng in enumerate(rngs):
                w = _lowpass(_lowpass(rng.standard_normal(n_out), a), a)
                w *= f.amplitude_m_s / max(np.abs(w).max(), 1e-300)
                out["vx"][i] += np.where(rest[i], w, 0.0)
        elif isinstance(f, WheelSpeedQuantisation):
            step = f.step_rad_s
            for name in WHEEL_SPEED_NAMES:
                x = out[name]
                slow = np.abs(x) * f.wheel_radius_m < f.below_speed_m_s
                x[slow] = np.sign(x[slow]) * np.floor(np.abs(x[slow]) / step) * step
        else:  # pragma: no cover - FAULT_KINDS is closed
            raise TypeError(f"unknown fault {f!r}")
    return out


def _lowpass(z: np.ndarray, a: float) -> np.ndarray:
    """First-order low-pass ``y_k = a y_(k-1) + (1 - a) z_k`` with ``y_0 = z_0``."""
    from scipy.signal import lfilter

    y, _ = lfilter([1.0 - a], [1.0, -a], z[1:], zi=[a * z[0]])
    return np.concatenate([z[:1], y])
