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
:func:`load_sensor_spec`); units are SI throughout. Fault layers listed in the spec
(:mod:`vehicle.faults`) are applied to the output last.

Modules by role: :mod:`vehicle.sensor_spec` (spec types and loading), this module (CAN
sampling and :func:`measure`), :mod:`vehicle.esp` (the ESP's speed estimate),
:mod:`vehicle.faults` (fault layers). Their public names stay importable from here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from vehicle.channels import SENSOR_NAMES, WHEEL_SPEED_NAMES
from vehicle.esp import (  # noqa: F401  (re-exported: the public names of vehicle.sensors)
    ESP_BRAKING_AX_M_S2,
    ESP_BRAKING_MAX_THROTTLE,
    ESP_MAX_SLOPE_M_S2,
    ESP_SLOPE_MARGIN_M_S2,
    esp_vx_estimate,
)
from vehicle.faults import apply_faults
from vehicle.params import VehicleParams
from vehicle.sensor_spec import (  # noqa: F401  (re-exported)
    CHANNEL_SPEC_FIELDS,
    SPECS_PACKAGE,
    ChannelSpec,
    SensorSpec,
    available_sensor_specs,
    load_sensor_spec,
    sensor_spec_from_mapping,
)

#: Ideal-signal keys :func:`measure` needs from the plant: every sensor channel but ``vx``.
IDEAL_SIGNAL_NAMES: tuple[str, ...] = tuple(n for n in SENSOR_NAMES if n != "vx")

# Fraction of a period added before flooring a time into a message index: a query that lands
# on a message instant up to round-off must see that message, not the previous one.
_EPS = 1e-9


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
        The channels of :data:`vehicle.channels.SENSOR_NAMES`, float64, SI units. Finite
        unless the spec lists faults that drop samples (NaN = missing, :mod:`vehicle.faults`).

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
