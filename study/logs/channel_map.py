"""Channel maps: how a log's columns become the data contract's channels (TOML, validated).

A map file has these tables (every key is checked; unknown keys, channels and units are
:class:`~vehicle.config.ConfigError` naming the map, the dotted key and the problem)::

    [reader]                      # optional: force a reader and set CSV options
    format = "csv"                # csv | parquet | mat | mdf | rosbag (default: the file's)
    delimiter = ","               # CSV; default sniffed from the header line
    decimal = "."                 # CSV
    skip_rows = 0                 # CSV rows under the header to skip (unit rows)

    [time]                        # optional for MDF, none for bags (own time stamps)
    column = "Time"
    unit = "s"                    # s or ms
    max_gap_s = 0.05              # optional; default 2.5 x the median time step

    [channels.yaw_rate]           # any of vehicle.channels.SENSOR_NAMES
    column = "YawRate"            # or a list of columns, averaged
    unit = "deg/s"                # see study.logs.units.UNITS
    flip = false                  # optional: the log's axis points the other way
    offset = 0.0                  # optional, in `unit`, added to the raw value before the flip

    [channels.road_wheel_angle]   # instead of steering_wheel_angle: x the vehicle's ratio
    column = ["SteerFL", "SteerFR"]
    unit = "rad"

    [truth.true_vy]               # any of vehicle.channels.TRUTH_NAMES; true_vy directly, or
    column = "vy"                 # true_sideslip together with true_vx
    unit = "m/s"

    [run]                         # optional: the runs table's fields
    manoeuvre = "lane_change"
    mu = 0.9                      # road friction if known (else the column truth.mu, or NaN)

    [[segments]]                  # optional: each is its own cell; default the whole log
    name = "lane change"
    start_s = 0.0
    end_s = 12.0

    [checks]                      # optional: import checks' limits and actions
    range = "mark_missing"        # out-of-range samples: mark_missing | keep | refuse
    rate = "mark_missing"         # samples changing faster than possible (steering glitches)
    units = "refuse"              # a channel off by a unit factor (3.6, 9.81, 57.3, 1000)
    time_unit = "refuse"          # a time step implausible for the declared time unit
    max_steering_rate_deg_s = 2000.0
    max_yaw_rate_deg_s = 143.0
    max_ay_g = 2.0

(see :mod:`study.logs.policy`; the steering-wheel range is the vehicle file's maximum angle).

Wheel speeds may be given as a linear speed (m/s, km/h): they are divided by the vehicle's
wheel radius, as the road-wheel angle is multiplied by its steering ratio.

A ROS bag's channels are message fields: ``topic`` and ``field`` (an attribute path, with
indices where the field is an array) instead of ``column``, e.g.::

    [channels.ay]
    topic = "/imu/data"           # sensor_msgs/msg/Imu
    field = "linear_acceleration.y"
    unit = "m/s^2"

A list of fields of the topic is averaged, as a list of columns. A map names either columns
(files) or topic fields (bags), never both; a bag's map has no ``[time]`` column (each message
has its own stamp, see :mod:`study.logs.rosbag`), and its segment times are seconds from the
bag's start.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from study.logs.policy import CheckPolicy
from study.logs.readers import FORMATS, ReaderOptions
from study.logs.rosbag import BagField, bag_column
from study.logs.units import UnitError, check_convertible
from vehicle.channels import SENSOR_NAMES, TRUTH_NAMES, WHEEL_SPEED_NAMES, unit_of
from vehicle.config import ConfigError, from_mapping, load_toml, param

#: The map key for a road-wheel angle given instead of ``steering_wheel_angle``.
ROAD_WHEEL_ANGLE = "road_wheel_angle"
_CHANNEL_KEYS = (*SENSOR_NAMES, ROAD_WHEEL_ANGLE)


@dataclass(frozen=True)
class ColumnSpec:
    """Where one contract channel comes from.

    Parameters
    ----------
    column : tuple of str
        Source column(s); several are averaged (e.g. the two front road-wheel angles). A bag's
        are ``topic:field`` (:func:`study.logs.rosbag.bag_column`), made from ``topic`` and
        ``field``.
    unit : str
        Unit of the source values (a key of :data:`study.logs.units.UNITS`).
    flip : bool
        Negate (the log's axis points the other way from the contract's).
    offset : float
        Added to the raw value before the flip, in ``unit`` (a known sensor bias, negated).
    topic : str or None
        A ROS bag's topic; ``None`` for a file with columns.
    field : tuple of str
        The topic's message field(s) (attribute paths); several are averaged.
    """

    column: tuple[str, ...]
    unit: str
    flip: bool = False
    offset: float = param("source unit", ge=-1e6, le=1e6, default=0.0)
    topic: str | None = None
    field: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """The column(s) as one string for messages."""
        return " + ".join(self.column)


@dataclass(frozen=True)
class TimeSpec:
    """The time column: name, unit (s or ms) and the step above which a gap is reported."""

    column: str | None = None
    unit: str = "s"
    max_gap_s: float | None = param("s", gt=0, le=60, default=None)


@dataclass(frozen=True)
class RunInfo:
    """Fields of the runs table the log cannot tell."""

    manoeuvre: str = "log"
    mu: float | None = param("1", gt=0, le=1.5, default=None)


@dataclass(frozen=True)
class Segment:
    """A time range of a log that is its own cell [s, in the log's time]."""

    name: str
    # In the log's time, which may be Unix time (1.7e9 s): beyond 1e10 s (the year 2286) a
    # time is a unit slip (ms or us for s) or garbage.
    start_s: float = param("s", ge=-1e10, le=1e10)
    end_s: float = param("s", ge=-1e10, le=1e10)


@dataclass(frozen=True)
class ChannelMap:
    """A validated channel map (see the module notes for the file layout)."""

    source: str
    reader: ReaderOptions
    time: TimeSpec
    channels: Mapping[str, ColumnSpec]
    truth: Mapping[str, ColumnSpec]
    run: RunInfo
    segments: tuple[Segment, ...]
    checks: CheckPolicy = CheckPolicy()

    @property
    def sensor_channels(self) -> tuple[str, ...]:
        """Contract sensor channels the map provides (road-wheel angle as steering)."""
        names = {"steering_wheel_angle" if k == ROAD_WHEEL_ANGLE else k for k in self.channels}
        return tuple(n for n in SENSOR_NAMES if n in names)

    @property
    def bag_fields(self) -> tuple[BagField, ...]:
        """The topic fields the map reads from a ROS bag (empty for a map of columns)."""
        return tuple(BagField(spec.topic, f, f"{table}.{key}")
                     for table, specs in (("channels", self.channels), ("truth", self.truth))
                     for key, spec in specs.items() if spec.topic is not None
                     for f in spec.field)

    @property
    def has_truth_vy(self) -> bool:
        """Whether the map gives lateral-velocity truth (directly or via sideslip and vx)."""
        return "true_vy" in self.truth or {"true_sideslip", "true_vx"} <= set(self.truth)


def _si_unit(key: str) -> tuple[str, ...]:
    if key == ROAD_WHEEL_ANGLE:
        return ("rad",)
    if key in WHEEL_SPEED_NAMES:
        return ("rad/s", "m/s")
    return (unit_of(key),)


def _column_spec(path: str, key: str, data: Any) -> ColumnSpec:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a table with column and unit, got {data!r}")
    data = dict(data)
    # A ROS bag's message field (a spec's own fields back as a mapping: topic None, field ()).
    if data.get("topic") is not None or data.get("field") not in (None, (), []):
        if "column" in data:
            raise ConfigError(f"{path}: give column (a file's) or topic and field (a ROS "
                              "bag's), not both")
        for need in ("topic", "field"):
            if data.get(need) is None:
                raise ConfigError(f"{path}.{need}: missing required key (a bag's channel "
                                  "is a field of a topic: give topic and field)")
        fld = data["field"]
        if isinstance(fld, str):
            data["field"] = [fld]
        elif not isinstance(fld, list) or not fld:
            raise ConfigError(f"{path}.field: expected a field name or a non-empty list")
        data["column"] = [bag_column(str(data["topic"]), str(f)) for f in data["field"]]
    col = data.get("column")
    if isinstance(col, str):
        data["column"] = [col]
    elif isinstance(col, list) and not col:
        raise ConfigError(f"{path}.column: expected a column name or a non-empty list")
    spec = from_mapping(ColumnSpec, data, _path=path)
    if spec.topic is not None and (not spec.topic or any(not f for f in spec.field)):
        raise ConfigError(f"{path}: empty topic or field name")
    if any(not c for c in spec.column):
        raise ConfigError(f"{path}.column: empty column name")
    errors = []
    for si in _si_unit(key):
        try:
            check_convertible(spec.unit, si)
            return spec
        except UnitError as exc:
            errors.append(str(exc))
    raise ConfigError(f"{path}.unit: {'; '.join(errors)}")


def _channel_table(path: str, data: Any, known: tuple[str, ...]) -> dict[str, ColumnSpec]:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a table of channels, got {data!r}")
    out = {}
    for key, spec in data.items():
        if key not in known:
            raise ConfigError(f"{path}.{key}: unknown channel; known channels: "
                              f"{', '.join(known)}")
        out[key] = _column_spec(f"{path}.{key}", key, spec)
    return out


def _parse(data: Mapping[str, Any]) -> ChannelMap:
    known = ("reader", "time", "channels", "truth", "run", "segments", "checks")
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown table; known tables: {', '.join(known)}")
    reader = from_mapping(ReaderOptions, data.get("reader", {}), _path="reader")
    if reader.format is not None and reader.format not in FORMATS:
        raise ConfigError(f"reader.format: expected one of {', '.join(FORMATS)}, got "
                          f"{reader.format!r}")
    if reader.skip_rows < 0:
        raise ConfigError(f"reader.skip_rows: expected >= 0, got {reader.skip_rows}")
    time = from_mapping(TimeSpec, data.get("time", {}), _path="time")
    try:
        check_convertible(time.unit, "s")
    except UnitError as exc:
        raise ConfigError(f"time.unit: {exc}") from None
    channels = _channel_table("channels", data.get("channels", {}), _CHANNEL_KEYS)
    if not channels:
        raise ConfigError("channels: the map gives no channel (expected [channels.<name>] "
                          f"tables for any of {', '.join(_CHANNEL_KEYS)})")
    if ROAD_WHEEL_ANGLE in channels and "steering_wheel_angle" in channels:
        raise ConfigError(f"channels.{ROAD_WHEEL_ANGLE}: give either steering_wheel_angle or "
                          f"{ROAD_WHEEL_ANGLE}, not both")
    truth = _channel_table("truth", data.get("truth", {}), TRUTH_NAMES)
    if "true_sideslip" in truth and "true_vy" not in truth and "true_vx" not in truth:
        raise ConfigError("truth.true_sideslip: lateral velocity from sideslip needs "
                          "truth.true_vx as well (vy = vx tan(sideslip))")
    _check_source_kind(channels, truth, time)
    run = from_mapping(RunInfo, data.get("run", {}), _path="run")
    if run.mu is not None and "mu" in truth:
        raise ConfigError("run.mu: give road friction either as run.mu or as truth.mu")
    raw_segments = data.get("segments", [])
    if not isinstance(raw_segments, list):
        raise ConfigError("segments: expected [[segments]] tables")
    segments = tuple(from_mapping(Segment, s, _path=f"segments[{i}]") if isinstance(s, Mapping)
                     else _bad_segment(i, s) for i, s in enumerate(raw_segments))
    seen = set()
    for i, s in enumerate(segments):
        if not s.name:
            raise ConfigError(f"segments[{i}].name: empty name")
        if s.name in seen:
            raise ConfigError(f"segments[{i}].name: {s.name!r} used twice")
        seen.add(s.name)
        if not s.end_s > s.start_s:
            raise ConfigError(f"segments[{i}]: end_s = {s.end_s} s must be after start_s = "
                              f"{s.start_s} s")
    try:
        checks = from_mapping(CheckPolicy, data.get("checks", {}), _path="checks")
    except ConfigError as exc:  # the policy's own checks do not know their table's name
        text = str(exc)
        raise ConfigError(text if text.startswith("checks") else f"checks.{text}") from None
    return ChannelMap(source="", reader=reader, time=time, channels=channels, truth=truth,
                      run=run, segments=segments, checks=checks)


def _check_source_kind(channels: Mapping[str, ColumnSpec], truth: Mapping[str, ColumnSpec],
                       time: TimeSpec) -> None:
    """A map names columns (a file's) or topic fields (a bag's), not both; bags need no time
    column."""
    specs = [(f"channels.{k}", s) for k, s in channels.items()]
    specs += [(f"truth.{k}", s) for k, s in truth.items()]
    bag = [k for k, s in specs if s.topic is not None]
    if bag and len(bag) < len(specs):
        cols = next(k for k, s in specs if s.topic is None)
        raise ConfigError(f"{cols}: column in a map of ROS topics ({bag[0]} has topic and "
                          "field): a map is for files (column) or for bags (topic, field)")
    if bag and time.column is not None:
        raise ConfigError("time.column: a map of ROS topics takes its time from the messages "
                          "(header stamp, else the bag's receive time): leave out [time] column")


def _bad_segment(i: int, value: Any) -> Segment:
    raise ConfigError(f"segments[{i}]: expected a table with name, start_s, end_s, got "
                      f"{value!r}")


def map_from_mapping(data: Mapping[str, Any], source: str = "<map>") -> ChannelMap:
    """Validate a parsed map.

    Raises
    ------
    ConfigError
        The message starts with ``source`` and names the dotted key.
    """
    try:
        cmap = _parse(data)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return dataclasses.replace(cmap, source=source)


def load_map(path: str | Path) -> ChannelMap:
    """Read and validate a channel-map TOML file.

    Raises
    ------
    ConfigError
        Unreadable file, invalid TOML, or any invalid entry (named with its dotted key).
    """
    path = Path(path)
    return map_from_mapping(load_toml(path), source=str(path))
