"""The data contract: every channel the toolkit exchanges, with its SI unit and meaning.

This module is the one place that names channels. Everything else (simulator, sensor model,
estimators, study, log import) refers to these tuples instead of typing column names again.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Channel:
    """One column of a stream.

    Parameters
    ----------
    name : str
        Column name in streams and parquet files.
    unit : str
        SI unit ("1" for dimensionless).
    meaning : str
        One-line description.
    """

    name: str
    unit: str
    meaning: str


TIME = Channel("t", "s", "time, strictly increasing, 200 Hz after resampling")

SENSOR_CHANNELS: tuple[Channel, ...] = (
    Channel("steering_wheel_angle", "rad", "steering-wheel angle (road-wheel = this / ratio)"),
    Channel("throttle", "1", "throttle opening, 0..1"),
    Channel("engine_speed", "rad/s", "engine speed"),
    Channel("gear", "1", "engaged gear (integer; 0 neutral, -1 reverse)"),
    Channel("wheel_speed_fl", "rad/s", "front-left wheel angular speed"),
    Channel("wheel_speed_fr", "rad/s", "front-right wheel angular speed"),
    Channel("wheel_speed_rl", "rad/s", "rear-left wheel angular speed"),
    Channel("wheel_speed_rr", "rad/s", "rear-right wheel angular speed"),
    Channel("ax", "m/s^2", "longitudinal acceleration from the body IMU"),
    Channel("ay", "m/s^2", "lateral acceleration from the body IMU (+left)"),
    Channel("yaw_rate", "rad/s", "yaw rate from the body IMU (+counter-clockwise from above)"),
    Channel("vx", "m/s", "longitudinal speed as the ESP estimates it from the wheel speeds"),
)

TRUTH_CHANNELS: tuple[Channel, ...] = (
    Channel("true_vx", "m/s", "longitudinal velocity at the CoG, body frame"),
    Channel("true_vy", "m/s", "lateral velocity at the CoG, body frame, +left"),
    Channel("true_yaw_rate", "rad/s", "true yaw rate"),
    Channel("true_sideslip", "rad", "body sideslip angle atan2(vy, vx)"),
    Channel("true_roll", "rad", "roll angle of the sprung mass (+ right side down)"),
    Channel("mu", "1", "road friction coefficient under the car"),
)

SENSOR_NAMES: tuple[str, ...] = tuple(c.name for c in SENSOR_CHANNELS)
TRUTH_NAMES: tuple[str, ...] = tuple(c.name for c in TRUTH_CHANNELS)
WHEEL_SPEED_NAMES: tuple[str, ...] = (
    "wheel_speed_fl",
    "wheel_speed_fr",
    "wheel_speed_rl",
    "wheel_speed_rr",
)
#: The five channels nearly every vehicle log has (used by reduced estimators).
BASIC_NAMES: tuple[str, ...] = ("steering_wheel_angle", "ax", "ay", "yaw_rate", "vx")

_ALL = {c.name: c for c in (TIME, *SENSOR_CHANNELS, *TRUTH_CHANNELS)}


def channel(name: str) -> Channel:
    """Look a channel up by name.

    Raises
    ------
    KeyError
        If the name is not part of the data contract; the message lists the known names.
    """
    try:
        return _ALL[name]
    except KeyError:
        raise KeyError(
            f"unknown channel {name!r}; known channels: {', '.join(sorted(_ALL))}"
        ) from None


def unit_of(name: str) -> str:
    """SI unit of a channel."""
    return channel(name).unit
