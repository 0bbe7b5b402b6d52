"""Sensor specifications: the CAN signal definitions of a car's sensor set, as validated,
frozen dataclasses loaded from TOML (``vehicle/data/sensors``), with optional fault layers
(:mod:`vehicle.faults`). No simulation here: :mod:`vehicle.sensors` turns a spec into streams.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from vehicle.channels import SENSOR_NAMES, WHEEL_SPEED_NAMES
from vehicle.config import ConfigError, check_range, from_mapping, load_toml, param
from vehicle.faults import FAULT_KINDS, fault_from_mapping

SPECS_PACKAGE = "vehicle.data.sensors"
#: The highest message or output rate a spec may ask for [Hz].
MAX_RATE_HZ = 10_000.0

#: Plausible errors per channel: the largest noise std, offset std and resolution a working
#: sensor of a production car has, in the channel's SI unit, and why. Beyond them a value is a
#: unit slip (degrees for radians, km/h for m/s) or a broken sensor, which is a fault layer's
#: job (:mod:`vehicle.faults`), not the spec's.
CHANNEL_ERROR_LIMITS: dict[str, tuple[str, float, str]] = {
    "steering_wheel_angle": ("rad", 0.2, "11 deg; steering-angle sensors resolve 0.1 deg"),
    "throttle": ("1", 0.2, "20 % of the pedal travel"),
    "engine_speed": ("rad/s", 100.0, "950 rpm"),
    "gear": ("1", 1.0, "one gear step"),
    "wheel_speed": ("rad/s", 5.0, "1.5 m/s at 0.31 m radius"),
    "ax": ("m/s^2", 10.0, "1 g; an unfiltered research accelerometer has 4 m/s^2"),
    "ay": ("m/s^2", 10.0, "1 g; an unfiltered research accelerometer has 4 m/s^2"),
    "yaw_rate": ("rad/s", 0.5, "29 deg/s; yaw-rate sensors have 0.1-0.5 deg/s"),
    "vx": ("m/s", 5.0, "18 km/h"),
}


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

    # Rates: CAN and IMU messages run at 10-1000 Hz; 10 kHz is beyond any vehicle bus and
    # would only fill memory. Delays are milliseconds (CAN plus filtering); 1 s is no sensor.
    rate_hz: float = param("Hz", gt=0, le=MAX_RATE_HZ, doc="native CAN message rate")
    noise_std: float = param("channel SI unit", ge=0, doc="white noise std per message")
    offset_std: float = param("channel SI unit", ge=0, doc="std of a per-run constant offset")
    resolution: float = param("channel SI unit", ge=0, doc="quantization step (0 = none)")
    delay_s: float = param("s", ge=0, le=1.0, doc="transport delay")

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

    output_rate_hz: float = param("Hz", gt=0, le=MAX_RATE_HZ, default=200.0,
                                  doc="ECU output grid rate")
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
                    {"gt": 0, "le": MAX_RATE_HZ, "unit": "Hz"})
        for name in CHANNEL_SPEC_FIELDS:
            spec = getattr(self, name)
            if not isinstance(spec, ChannelSpec):
                raise ConfigError(f"{prefix}{name}: expected a ChannelSpec, got {spec!r}")
            unit, limit, why = CHANNEL_ERROR_LIMITS[name]
            for field_name in ("noise_std", "offset_std", "resolution"):
                try:
                    check_range(f"{prefix}{name}.{field_name}", float(getattr(spec, field_name)),
                                {"ge": 0, "le": limit, "unit": unit})
                except ConfigError as exc:
                    raise ConfigError(f"{exc} (the limit: {why})") from None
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
