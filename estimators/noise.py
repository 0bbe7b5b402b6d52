"""Default noise levels of the model-based estimators, derived from the sensor spec.

Measurement noise variance of each measured channel (SI units squared)::

    R = noise_std^2 + resolution^2 / 12 + offset_std^2 + latency^2 + model^2

* ``noise_std``, ``resolution``, ``offset_std``: from :func:`vehicle.sensors.load_sensor_spec`.
  Quantisation is uniform over one step (variance ``q^2/12``). The offset is a bias the filters do
  not estimate, so it enters as error.
* ``latency``: a channel sampled at ``rate_hz`` with transport delay ``delay_s`` and resampled to
  200 Hz by zero-order hold lags the truth by ``delay_s + 0.5 / rate_hz`` on average; times the
  RMS rate of change in a lane change (yaw acceleration about 0.5 rad/s^2, jerk about 5 m/s^3,
  ax about 1 m/s^2 for vx) it is an error the model does not have.
* ``model``: what the 3-DOF model leaves out. For ``ay`` that is mainly gravity through body roll
  (roll gradient about 4 deg/g: 0.2-0.35 m/s^2 at 5-8 m/s^2) and the load transfer the axle law
  ignores: 0.25 m/s^2. Yaw rate and vx are states, not model outputs: 0.
"""

from __future__ import annotations

import math

from estimators.model import OUTPUT_CHANNELS

#: RMS rate of change of each measured channel in a lane change [unit/s].
RATE_OF_CHANGE_RMS: dict[str, float] = {"yaw_rate": 0.5, "ay": 5.0, "vx": 1.0}
#: Model error of each output [unit], see the module docstring.
MODEL_ERROR_STD: dict[str, float] = {"yaw_rate": 0.0, "ay": 0.25, "vx": 0.0}

#: Process noise spectral densities (states vx, vy, yaw_rate) [(m/s)^2/s, (m/s)^2/s,
#: (rad/s)^2/s]: vx from the ax offset and noise; vy and yaw rate from tyre-law and friction error.
PROCESS_NOISE_DEFAULT: tuple[float, float, float] = (0.02, 0.05, 0.02)


def measurement_std(sensor_spec: str = "default") -> tuple[float, ...]:
    """Standard deviation [SI] of each measured channel, in :data:`OUTPUT_CHANNELS` order."""
    from vehicle.sensors import load_sensor_spec

    spec = load_sensor_spec(sensor_spec)
    stds = []
    for name in OUTPUT_CHANNELS:
        ch = getattr(spec, name)
        latency = ch.delay_s + 0.5 / ch.rate_hz
        var = (
            ch.noise_std**2
            + ch.resolution**2 / 12.0
            + ch.offset_std**2
            + (RATE_OF_CHANGE_RMS[name] * latency) ** 2
            + MODEL_ERROR_STD[name] ** 2
        )
        stds.append(math.sqrt(var))
    return tuple(stds)
