"""Production-like sensor streams: what an ECU sees on CAN, resampled to the 200 Hz grid.

The truth plant records "ideal sensor" signals on its own uniform grid (1 kHz). :func:`measure`
turns them into the 12 sensor channels of the data contract (:data:`vehicle.channels.SENSOR_NAMES`)
the way a production car delivers them. Each channel is a CAN message stream:

1. **Sampling.** Message ``k`` of a run is sampled at ``tau_k = t[0] + phase + k / rate_hz``,
   where ``phase`` is drawn per run, uniform in ``[0, 1 / rate_hz)`` (CAN message cycles are not
   synchronised with the ECU's task). The sampled value is the plant's value at ``tau_k``: the
   latest plant record at or before ``tau_k`` (the plant's own zero-order hold).
2. **Transport delay.** The message arrives at ``tau_k + delay_s``: the ECU, at each arrival,
   sees the value the plant had ``delay_s`` earlier.
3. **Errors.** A per-run constant offset (``offset_std``; the residual after the ESP's own offset
   compensation), white noise per message (``noise_std``), then quantization to ``resolution``
   (round to the nearest multiple). ``throttle`` is clipped to [0, 1] after the noise (and again
   after the quantization). ``gear`` takes no offset and no noise and stays integer.
4. **Resampling.** The ECU holds the latest received message: the 200 Hz output is a zero-order
   hold of the arrivals. Before a run's first message has arrived the output holds that first
   message's value (the first available value, extended backwards), so every output sample is
   finite.

The four wheel speeds travel in one ESP message: they share the sampling phase, while their
offsets and noise are drawn independently per wheel. ``vx`` is not truth plus noise: the ESP
estimates it from the measured wheel speeds (:func:`esp_vx_estimate`) at every wheel-speed
message, and the estimate leaves on its own message through the ``vx`` :class:`ChannelSpec`
(rate, delay, resolution; its sampling cycle is locked to the wheel-speed cycle).

Reproducibility: run ``i``'s draws come only from ``seeds[i]``, one independent
:class:`numpy.random.SeedSequence` sub-stream per channel (``spawn_key`` = the channel's index
in ``SENSOR_NAMES``), drawn in a fixed order (phase, offset, noise per message). A run therefore
gives the same bits alone, inside any batch, or in any chunking of a batch.

Specifications ship as TOML under ``vehicle/data/sensors`` (:func:`available_sensor_specs`,
:func:`load_sensor_spec`); units are SI throughout.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from vehicle.channels import SENSOR_NAMES, WHEEL_SPEED_NAMES
from vehicle.config import ConfigError, check_range, from_mapping, load_toml, param
from vehicle.faults import FAULT_KINDS, apply_faults, fault_from_mapping
from vehicle.params import VehicleParams

SPECS_PACKAGE = "vehicle.data.sensors"

#: Ideal-signal keys :func:`measure` needs from the plant: every sensor channel but ``vx``.
IDEAL_SIGNAL_NAMES: tuple[str, ...] = tuple(n for n in SENSOR_NAMES if n != "vx")

#: ESP vx estimator: measured ax (m/s^2) below which the car counts as braking. Coasting drag
#: of this car is about -0.3 to -0.5 m/s^2 at motorway speed, so -0.5 separates real braking
#: (where every wheel may carry brake slip and the fastest one is the best speed reference).
ESP_BRAKING_AX_M_S2 = -0.5
#: ...and only while the measured throttle is below this (1): with throttle applied the driven
#: wheels may carry drive slip, so the fastest wheel is not trusted then.
ESP_BRAKING_MAX_THROTTLE = 0.05
#: Slack (m/s^2) added to |measured ax| in the estimate's slope limit. It covers the terms the
#: specific force misses in dvx/dt (yaw_rate * vy, up to about 1 m/s^2 in a J-turn) and the
#: accelerometer's noise and offset.
ESP_SLOPE_MARGIN_M_S2 = 2.0
#: Absolute cap (m/s^2) on the estimate's slope: no car on tyres accelerates or brakes harder.
ESP_MAX_SLOPE_M_S2 = 15.0

# Fraction of a period added before flooring a time into a message index: a query that lands
# on a message instant up to round-off must see that message, not the previous one.
_EPS = 1e-9


# ---------------------------------------------------------------------------------------------
# Specification types
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class ChannelSpec:
    """One CAN signal: native rate, error model and transport delay.

    Parameters
    ----------
    rate_hz : float
        Native message rate, Hz (> 0).
    noise_std : float
        Standard deviation of white noise added per message, in the channel's SI unit (>= 0).
    offset_std : float
        Standard deviation of a per-run constant offset, in the channel's SI unit (>= 0): the
        residual after the ESP's offset compensation, not the raw sensor's offset.
    resolution : float
        Quantization step, in the channel's SI unit (>= 0; 0 = no quantization).
    delay_s : float
        Transport delay from sampling to arrival at the ECU, s (>= 0).
    """

    rate_hz: float = param("Hz", gt=0, doc="native CAN message rate")
    noise_std: float = param("channel SI unit", ge=0, doc="white noise std per message")
    offset_std: float = param("channel SI unit", ge=0, doc="std of a per-run constant offset")
    resolution: float = param("channel SI unit", ge=0, doc="quantization step (0 = none)")
    delay_s: float = param("s", ge=0, doc="transport delay")

    def __post_init__(self) -> None:
        # from_mapping checks ranges before construction; this also guards direct construction.
        self.validate()

    def validate(self, prefix: str = "") -> None:
        """Raise :class:`ConfigError` naming the first field out of its range."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ConfigError(f"{prefix}{f.name}: expected a number, got {value!r}")
            check_range(f"{prefix}{f.name}", float(value), f.metadata)


#: Field names of :class:`SensorSpec` that hold a :class:`ChannelSpec`, in contract order.
CHANNEL_SPEC_FIELDS: tuple[str, ...] = (
    "steering_wheel_angle",
    "throttle",
    "engine_speed",
    "gear",
    "wheel_speed",
    "ax",
    "ay",
    "yaw_rate",
    "vx",
)


@dataclass(frozen=True, kw_only=True)
class SensorSpec:
    """The sensor set of a car: one :class:`ChannelSpec` per CAN signal, and the ECU's rate.

    Parameters
    ----------
    output_rate_hz : float
        Rate of the ECU's resampled output grid, Hz (default 200, the data contract's rate).
    steering_wheel_angle, throttle, engine_speed, gear, ax, ay, yaw_rate : ChannelSpec
        One spec per channel (units as in :mod:`vehicle.channels`). ``gear`` must have zero
        noise and offset and a resolution of 0 or 1: it stays an integer.
    wheel_speed : ChannelSpec
        Shared by the four wheel-speed channels (rad/s); draws are independent per wheel.
    vx : ChannelSpec
        The ESP's vx message (m/s): its rate, resolution and delay. Its error comes from the
        wheel speeds, so ``noise_std`` and ``offset_std`` are normally 0 (extra error if not).
    name : str
        Label for provenance; :func:`load_sensor_spec` fills in the preset name or file stem.
    faults : tuple of faults
        Fault layers (:mod:`vehicle.faults`) applied in order to the 200 Hz output; empty by
        default (the output is then untouched). TOML: ``[[faults]]`` tables with a ``kind``.
    """

    output_rate_hz: float = param("Hz", gt=0, default=200.0, doc="ECU output grid rate")
    steering_wheel_angle: ChannelSpec = param("rad")
    throttle: ChannelSpec = param("1")
    engine_speed: ChannelSpec = param("rad/s")
    gear: ChannelSpec = param("1")
    wheel_speed: ChannelSpec = param("rad/s")
    ax: ChannelSpec = param("m/s^2")
    ay: ChannelSpec = param("m/s^2")
    yaw_rate: ChannelSpec = param("rad/s")
    vx: ChannelSpec = param("m/s")
    name: str = param("", default="", doc="label for provenance")
    faults: tuple[Any, ...] = param("", default=(), doc="fault layers, applied in order")

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, prefix: str = "") -> None:
        """Raise :class:`ConfigError` naming the field that breaks a cross-field rule."""
        check_range(f"{prefix}output_rate_hz", float(self.output_rate_hz),
                    {"gt": 0, "unit": "Hz"})
        for name in CHANNEL_SPEC_FIELDS:
            if not isinstance(getattr(self, name), ChannelSpec):
                raise ConfigError(f"{prefix}{name}: expected a ChannelSpec, got "
                                  f"{getattr(self, name)!r}")
        g = self.gear
        for field_name in ("noise_std", "offset_std"):
            if getattr(g, field_name) != 0:
                raise ConfigError(f"{prefix}gear.{field_name}: the gear is an integer and takes "
                                  f"no noise or offset; expected 0, got {getattr(g, field_name)}")
        if g.resolution not in (0.0, 1.0):
            raise ConfigError(f"{prefix}gear.resolution: the gear is an integer; expected 0 or 1, "
                              f"got {g.resolution}")
        for k, f in enumerate(self.faults):
            if type(f) not in FAULT_KINDS.values():
                raise ConfigError(f"{prefix}faults[{k}]: expected a fault of a kind in "
                                  f"{', '.join(FAULT_KINDS)}, got {f!r}")

    def channel(self, sensor_name: str) -> ChannelSpec:
        """The :class:`ChannelSpec` behind a contract channel name (wheel speeds share one)."""
        if sensor_name in WHEEL_SPEED_NAMES:
            return self.wheel_speed
        if sensor_name not in SENSOR_NAMES:
            raise KeyError(f"unknown sensor channel {sensor_name!r}; known: "
                           f"{', '.join(SENSOR_NAMES)}")
        return getattr(self, sensor_name)


def available_sensor_specs() -> list[str]:
    """Names of the sensor specifications shipped with the package."""
    root = resources.files(SPECS_PACKAGE)
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def sensor_spec_from_mapping(data: Mapping[str, Any]) -> SensorSpec:
    """Build and validate a :class:`SensorSpec` from a parsed mapping (TOML layout); the
    ``faults`` list holds tables with a ``kind`` (:func:`vehicle.faults.fault_from_mapping`)."""
    rest = dict(data)
    raw = rest.pop("faults", [])
    if not isinstance(raw, list | tuple):
        raise ConfigError(f"faults: expected a list of tables ([[faults]]), got {raw!r}")
    faults = tuple(fault_from_mapping(f, f"faults[{k}]") for k, f in enumerate(raw))
    spec = from_mapping(SensorSpec, rest)
    return dataclasses.replace(spec, faults=faults) if faults else spec


def load_sensor_spec(name_or_path: str | Path = "default") -> SensorSpec:
    """Load a sensor specification from a shipped name or a TOML file path.

    Parameters
    ----------
    name_or_path : str or Path
        A shipped name (see :func:`available_sensor_specs`) or the path of a TOML file laid out
        like ``vehicle/data/sensors/default.toml``.

    Raises
    ------
    ConfigError
        Unknown name (the message lists the known ones), unreadable file, or an invalid field
        (the message names its dotted path, e.g. ``yaw_rate.noise_std``).
    """
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        data = load_toml(path)
        source, label = str(path), path.stem
    else:
        names = available_sensor_specs()
        if str(name_or_path) not in names:
            raise ConfigError(
                f"sensor spec {str(name_or_path)!r} unknown; known specs: {', '.join(names)} "
                "(or give the path of a .toml file)"
            )
        res = resources.files(SPECS_PACKAGE) / f"{name_or_path}.toml"
        data = load_toml(Path(str(res)))
        source, label = f"sensor spec {name_or_path}", str(name_or_path)
    try:
        spec = sensor_spec_from_mapping(data)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return spec if spec.name else dataclasses.replace(spec, name=label)


# ---------------------------------------------------------------------------------------------
# Message streams
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Stream:
    """Messages of one channel for a batch: ``values[i, k]`` arrives at ``first[i] + k*period``."""

    values: np.ndarray  # (n_runs, n_msg), SI
    first: np.ndarray  # (n_runs,) arrival instant of message 0, s
    period: float  # s

    def index(self, query: np.ndarray) -> np.ndarray:
        """Flat indices into ``values`` of the latest message arrived at each ``query`` time.

        ``query`` has shape (m,) (the same times for every run) or (n_runs, m). Before a run's
        first arrival the index is that of its first message (the first value held backwards).
        """
        n_runs, n_msg = self.values.shape
        # (query - first) / period in one pass, floored and clipped in place: this runs on the
        # full output grid of every channel, so temporaries are kept to one.
        k = np.asarray(query, dtype=float) / self.period
        k = (k[None, :] if k.ndim == 1 else k) - (self.first / self.period - _EPS)[:, None]
        np.floor(k, out=k)
        np.clip(k, 0, n_msg - 1, out=k)
        k += (np.arange(n_runs) * n_msg)[:, None]
        return k.astype(np.intp)

    def hold(self, query: np.ndarray) -> np.ndarray:
        """Latest arrived value at each query time, shape (n_runs, m); see :meth:`index`."""
        return self.values.ravel().take(self.index(query))


def _n_messages(duration_s: float, period_s: float) -> int:
    """Messages sampled within a record of ``duration_s`` (phase 0 gives the most)."""
    return int(math.floor(duration_s / period_s + _EPS)) + 1


@dataclass
class _Draws:
    """Standard-normal and uniform draws of one channel for a batch (scaled later)."""

    phase_u: np.ndarray  # (n_runs,) uniform [0, 1)
    offset_z: np.ndarray  # (n_runs,) standard normal
    noise_z: np.ndarray | None  # (n_runs, n_msg) standard normal, None when noise_std == 0


def _draw(seeds: Sequence[int], n_msg: dict[str, int], noisy: dict[str, bool]) -> dict[str, _Draws]:
    """Per-run, per-channel draws; run i's come only from seeds[i] (see the module docstring).

    This is the one loop over runs: a run's draws must depend on its own seed alone, so each
    run needs its own generators. Each call draws a whole channel's samples at once.
    """
    n = len(seeds)
    out = {
        name: _Draws(np.empty(n), np.empty(n), np.empty((n, n_msg[name])) if noisy[name] else None)
        for name in SENSOR_NAMES
    }
    for i, seed in enumerate(seeds):
        for c, name in enumerate(SENSOR_NAMES):
            # spawn_key=(c,) is exactly SeedSequence(seed).spawn(...)[c]: a fixed, independent
            # sub-stream per channel, whatever the other channels' rates or noise settings.
            rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(c,))))
            d = out[name]
            d.phase_u[i] = rng.random()
            d.offset_z[i] = rng.standard_normal()
            if d.noise_z is not None:
                rng.standard_normal(out=d.noise_z[i])
    return out


def _finish(name: str, values: np.ndarray, cs: ChannelSpec, d: _Draws) -> np.ndarray:
    """Apply offset, noise, clipping and quantization to sampled values (n_runs, n_msg)."""
    if name == "gear":
        # Integer signal: no noise or offset (SensorSpec.validate enforces it), exact integers.
        return np.rint(values)
    values = values + cs.offset_std * d.offset_z[:, None]
    if d.noise_z is not None:
        values += cs.noise_std * d.noise_z
    if name == "throttle":
        np.clip(values, 0.0, 1.0, out=values)
    if cs.resolution > 0:
        values = np.round(values / cs.resolution) * cs.resolution
        if name == "throttle":
            # Only matters for a step that does not divide 1; keeps the contract's range.
            np.clip(values, 0.0, 1.0, out=values)
    return values


# ---------------------------------------------------------------------------------------------
# ESP longitudinal speed
# ---------------------------------------------------------------------------------------------


def esp_vx_estimate(
    wheel_speeds: np.ndarray,
    yaw_rate: np.ndarray,
    steering_wheel_angle: np.ndarray,
    ax: np.ndarray,
    throttle: np.ndarray,
    period_s: float,
    vehicle: VehicleParams,
) -> np.ndarray:
    """The ESP's longitudinal-speed estimate from measured wheel speeds, per message.

    Algorithm, at every wheel-speed message ``k`` (all inputs are what the ESP has then):

    1. Ground speed of each wheel, ``v_w = omega_w * R`` with ``R = vehicle.wheel_radius_m``
       (free rolling assumed).
    2. Correct each corner to the CoG's longitudinal speed, with the measured yaw rate ``r``.
       A rear wheel at lateral position ``y`` (``+t_r/2`` left, ``-t_r/2`` right) rolls at
       ``vx - r y``, so ``vx_rl = v_rl + r t_r/2`` and ``vx_rr = v_rr - r t_r/2``. A front wheel
       rolls along its heading, steered by ``delta = steering_wheel_angle / steering_ratio``
       (parallel steer). Neglecting the front slip angle, the front axle centre moves along
       that heading (lateral speed ``vx tan(delta)``), so a front wheel rolls at
       ``(vx - r y) cos(delta) + vx tan(delta) sin(delta)``; inverted:
       ``vx_fl = v_fl cos(delta) + r (t_f/2) cos(delta)^2`` and
       ``vx_fr = v_fr cos(delta) - r (t_f/2) cos(delta)^2`` (the cos correction). The residual
       of the front correction is about ``vx * delta * alpha_f`` (front slip angle
       ``alpha_f``, rad): second order, under 0.5 % at delta = 0.1 rad, alpha_f = 0.05 rad.
    3. Combine. Braking (measured ``ax < ESP_BRAKING_AX_M_S2`` with the throttle below
       ``ESP_BRAKING_MAX_THROTTLE``): every wheel may carry brake slip, so take the fastest
       corrected wheel. Otherwise (driving, coasting): the mean of the non-driven axle's two
       corrected wheels, which carry no drive slip (``vehicle.powertrain.driven_axle``).
    4. Limit the slope: ``|v_k - v_(k-1)| <= min(|ax_k| + ESP_SLOPE_MARGIN_M_S2,
       ESP_MAX_SLOPE_M_S2) * period_s``, so a spinning or locking wheel (or all four in an ABS
       cycle) cannot drag the estimate faster than the car can change speed. The first message
       starts the estimate unlimited.

    Parameters
    ----------
    wheel_speeds : ndarray, shape (4, n_runs, n_msg)
        Measured wheel angular speeds FL, FR, RL, RR, rad/s.
    yaw_rate : ndarray, shape (n_runs, n_msg)
        Measured yaw rate, rad/s (+ counter-clockwise from above).
    steering_wheel_angle : ndarray, shape (n_runs, n_msg)
        Measured steering-wheel angle, rad.
    ax : ndarray, shape (n_runs, n_msg)
        Measured longitudinal specific force, m/s^2.
    throttle : ndarray, shape (n_runs, n_msg)
        Measured throttle opening, 1.
    period_s : float
        Time between messages, s.
    vehicle : VehicleParams
        Wheel radius, tracks, steering ratio and driven axle.

    Returns
    -------
    ndarray, shape (n_runs, n_msg)
        Estimated longitudinal speed at the CoG, m/s.
    """
    v = np.asarray(wheel_speeds, dtype=float) * vehicle.wheel_radius_m
    cos_d = np.cos(steering_wheel_angle / vehicle.steering_ratio)
    half_f = 0.5 * vehicle.track_front_m * yaw_rate * cos_d**2
    half_r = 0.5 * vehicle.track_rear_m * yaw_rate
    corner = np.stack((v[0] * cos_d + half_f, v[1] * cos_d - half_f,
                       v[2] + half_r, v[3] - half_r))
    free = (2, 3) if vehicle.powertrain.driven_axle == "front" else (0, 1)
    driving = 0.5 * (corner[free[0]] + corner[free[1]])
    braking = (ax < ESP_BRAKING_AX_M_S2) & (throttle < ESP_BRAKING_MAX_THROTTLE)
    cand = np.where(braking, corner.max(axis=0), driving)
    step = np.minimum(np.abs(ax) + ESP_SLOPE_MARGIN_M_S2, ESP_MAX_SLOPE_M_S2) * period_s
    # The slope limit is a recursion: loop over messages (50 Hz), vectorized over runs, on
    # time-major copies so each step touches contiguous memory.
    cand_t, step_t = np.ascontiguousarray(cand.T), np.ascontiguousarray(step.T)
    est = np.empty_like(cand_t)
    est[0] = cand_t[0]
    for k in range(1, est.shape[0]):
        np.minimum(np.maximum(cand_t[k], est[k - 1] - step_t[k]), est[k - 1] + step_t[k],
                   out=est[k])
    return est.T.copy()


# ---------------------------------------------------------------------------------------------
# Measurement
# ---------------------------------------------------------------------------------------------


def _validate(
    signals: Mapping[str, np.ndarray], t: np.ndarray, spec: SensorSpec, seeds: Sequence[int]
) -> tuple[np.ndarray, float, dict[str, np.ndarray]]:
    """Check the inputs; return (t as float64, plant step in s, the needed signals)."""
    if not isinstance(spec, SensorSpec):
        raise TypeError(f"spec: expected a SensorSpec, got {type(spec).__name__}")
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"t: expected a 1-D array of at least 2 times, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t: contains NaN or infinite values")
    dts = np.diff(t)
    if np.any(dts <= 0):
        i = int(np.flatnonzero(dts <= 0)[0])
        raise ValueError(f"t: expected strictly increasing times, but t[{i + 1}] = {t[i + 1]!r} "
                         f"<= t[{i}] = {t[i]!r}")
    dt = (t[-1] - t[0]) / (t.size - 1)
    dev = np.abs(dts - dt)
    if dev.max() > 1e-6 * dt:
        i = int(np.argmax(dev))
        raise ValueError(f"t: expected a uniform grid (step {dt!r} s), but t[{i + 1}] - t[{i}] = "
                         f"{dts[i]!r} s")
    missing = [k for k in IDEAL_SIGNAL_NAMES if k not in signals]
    if missing:
        raise ValueError(f"signals: missing {', '.join(missing)}; expected keys: "
                         f"{', '.join(IDEAL_SIGNAL_NAMES)}")
    arrays: dict[str, np.ndarray] = {}
    shape: tuple[int, ...] | None = None
    for k in IDEAL_SIGNAL_NAMES:
        x = np.asarray(signals[k])
        if x.ndim != 2 or x.shape[1] != t.size:
            raise ValueError(f"signals[{k!r}]: expected shape (n_runs, {t.size}) to match t, "
                             f"got {x.shape}")
        if shape is None:
            shape = x.shape
        elif x.shape != shape:
            raise ValueError(f"signals[{k!r}]: expected shape {shape} like "
                             f"signals[{IDEAL_SIGNAL_NAMES[0]!r}], got {x.shape}")
        if not np.issubdtype(x.dtype, np.floating):
            x = x.astype(float)
        # One reduction is cheap; only a non-finite sum needs the element-wise search.
        if not np.isfinite(np.sum(x)):
            bad = ~np.isfinite(x)
            if bad.any():
                run, j = np.argwhere(bad)[0]
                raise ValueError(f"signals[{k!r}]: non-finite value {x[run, j]!r} at run {run}, "
                                 f"t = {t[j]!r} s (NaN or infinity)")
        arrays[k] = x
    assert shape is not None
    if shape[0] < 1:
        raise ValueError("signals: expected at least one run, got n_runs = 0")
    if len(seeds) != shape[0]:
        raise ValueError(f"seeds: expected one seed per run (n_runs = {shape[0]}), got "
                         f"{len(seeds)}")
    for i, s in enumerate(seeds):
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0:
            raise ValueError(f"seeds[{i}]: expected a non-negative integer, got {s!r}")
    in_rate = 1.0 / dt
    rates = {"output_rate_hz": spec.output_rate_hz}
    rates.update({f"{n}.rate_hz": getattr(spec, n).rate_hz for n in CHANNEL_SPEC_FIELDS})
    for label, rate in rates.items():
        if rate > in_rate * (1 + 1e-9):
            raise ValueError(f"spec.{label}: {rate!r} Hz is above the input record's rate "
                             f"{in_rate:.6g} Hz; record the plant faster or lower the rate")
    return t, dt, arrays


def measure(
    signals: Mapping[str, np.ndarray],
    t: np.ndarray,
    spec: SensorSpec,
    vehicle: VehicleParams,
    seeds: Sequence[int],
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Turn the plant's ideal signals into the ECU's sensor channels at ``spec.output_rate_hz``.

    See the module docstring for the message model (sampling phase, delay, offset, noise,
    quantization, zero-order hold; the first message's value is held before it arrives) and
    :func:`esp_vx_estimate` for ``vx``.

    Parameters
    ----------
    signals : mapping of str to ndarray, each shape (n_runs, n_t)
        Ideal sensor signals on the grid ``t``, keyed by :data:`IDEAL_SIGNAL_NAMES` (every
        contract sensor channel but ``vx``), SI units; float32 or float64. Extra keys are
        ignored.
    t : ndarray, shape (n_t,)
        Uniform, strictly increasing plant record times, s.
    spec : SensorSpec
        Sensor specification; no channel rate may exceed the record's rate ``1 / dt``.
    vehicle : VehicleParams
        Used by the ESP's vx estimate (wheel radius, tracks, steering ratio, driven axle).
    seeds : sequence of int
        One non-negative seed per run; run ``i``'s draws depend on ``seeds[i]`` only.

    Returns
    -------
    t_out : ndarray, shape (n_out,)
        Output times, s: ``t[0] + j / output_rate_hz`` up to ``t[-1]``.
    channels : dict of str to ndarray, each shape (n_runs, n_out)
        The channels of :data:`vehicle.channels.SENSOR_NAMES`, float64, SI units.

    Raises
    ------
    ValueError
        A missing signal key (the message lists the expected ones), a wrong shape, a
        non-finite value, ``t`` not strictly increasing or not uniform, a rate above the
        record's rate, or ``len(seeds) != n_runs``; the message names the argument.
    """
    t, dt, x = _validate(signals, t, spec, seeds)
    t0, duration = float(t[0]), float(t[-1] - t[0])
    n_t = t.size
    n_out = _n_messages(duration, 1.0 / spec.output_rate_hz)
    t_out = t0 + np.arange(n_out) / spec.output_rate_hz

    n_msg = {n: _n_messages(duration, 1.0 / spec.channel(n).rate_hz) for n in SENSOR_NAMES}
    noisy = {n: n != "gear" and spec.channel(n).noise_std > 0 for n in SENSOR_NAMES}
    draws = _draw(seeds, n_msg, noisy)

    streams: dict[str, _Stream] = {}
    # The four wheel speeds travel in one message: they share the front-left draw's phase.
    wheel_phase_u = draws[WHEEL_SPEED_NAMES[0]].phase_u
    wheel_first: np.ndarray | None = None
    for name in IDEAL_SIGNAL_NAMES:
        cs = spec.channel(name)
        period = 1.0 / cs.rate_hz
        u = wheel_phase_u if name in WHEEL_SPEED_NAMES else draws[name].phase_u
        phase = u * period
        first = t0 + phase + cs.delay_s
        if name in WHEEL_SPEED_NAMES:
            # One array object for the four wheels, so the output indexing is shared.
            wheel_first = first if wheel_first is None else wheel_first
            first = wheel_first
        # Message k samples the plant at t0 + phase + k * period: the latest record at or
        # before it. Sampling first keeps the float32 input uncopied.
        idx = np.floor((phase[:, None] + period * np.arange(n_msg[name])) / dt + _EPS)
        idx = np.clip(idx, 0, n_t - 1).astype(np.intp)
        sampled = np.take_along_axis(x[name], idx, axis=1).astype(float)
        values = _finish(name, sampled, cs, draws[name])
        streams[name] = _Stream(values, first, period)

    # ESP vx: computed as each wheel-speed message is ready, from what the ESP has then.
    ws = streams[WHEEL_SPEED_NAMES[0]]
    n_ws = ws.values.shape[1]
    ready = ws.first[:, None] + ws.period * np.arange(n_ws)
    est = esp_vx_estimate(
        np.stack([streams[n].values for n in WHEEL_SPEED_NAMES]),
        streams["yaw_rate"].hold(ready),
        streams["steering_wheel_angle"].hold(ready),
        streams["ax"].hold(ready),
        streams["throttle"].hold(ready),
        ws.period,
        vehicle,
    )
    est_stream = _Stream(est, ws.first, ws.period)
    cs = spec.vx
    period = 1.0 / cs.rate_hz
    # The vx message cycle is locked to the wheel-speed cycle (same ESP task), so its k-th
    # sample is taken when a wheel-speed message is ready and leaves delay_s later.
    sample_at = ws.first[:, None] + period * np.arange(n_msg["vx"])
    values = _finish("vx", est_stream.hold(sample_at), cs, draws["vx"])
    streams["vx"] = _Stream(values, ws.first + cs.delay_s, period)

    channels: dict[str, np.ndarray] = {}
    last_key, idx = None, None
    for name in SENSOR_NAMES:
        st = streams[name]
        # The four wheel speeds (adjacent in SENSOR_NAMES) share one arrival schedule: index
        # the output grid once for them; only the latest index array is kept alive.
        key = (id(st.first), st.period, st.values.shape[1])
        if key != last_key:
            last_key, idx = key, st.index(t_out)
        channels[name] = st.values.ravel().take(idx)
    if spec.faults:
        channels = apply_faults(t_out, channels, spec.faults, seeds)
    return t_out, channels
