"""ROS bags as logs: ROS 2 (MCAP or SQLite3 storage) and ROS 1, read with ``rosbags``.

No ROS installation is needed: the pure-Python ``rosbags`` package (the ``logs`` extra) reads
the bag and deserialises its messages with the type definitions the bag carries (ROS 2 bags
without them: the newest ROS 2 distribution's standard types).

A bag's channel is a message field of a topic, named in the channel map by ``topic`` and
``field``: an attribute path with optional array indices, e.g. ``linear_acceleration.y``
(sensor_msgs/msg/Imu), ``twist.linear.x`` (geometry_msgs/msg/TwistStamped), ``data``
(std_msgs/msg/Float64), ``orientation_covariance[8]``. Every field is checked against the
message definition before a message is read; an unknown topic or field is a
:class:`~study.logs.errors.LogError` listing the bag's topics or the message's fields.

Each topic keeps its own time stamps (the importer resamples all channels onto one 200 Hz
grid): the message's header stamp where its type has a ``header`` (``std_msgs/Header``), else
the time the bag recorded it, both in seconds from the bag's start (its earliest recorded
message). Which topic has which is returned as a note for the import warnings.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from study.logs.errors import LogError

#: Most names listed in one message (topics, fields).
_SHOWN = 40
_NUMERIC = frozenset({"bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32",
                      "uint32", "int64", "uint64", "float32", "float64"})
_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


@dataclass(frozen=True)
class BagField:
    """One message field a channel map asks for.

    Parameters
    ----------
    topic : str
        The topic, as the bag names it (``/imu/data``).
    field : str
        Attribute path in the topic's message, with indices: ``linear_acceleration.y``.
    key : str
        The map entry that wants it (``channels.ay``), for messages.
    """

    topic: str
    field: str
    key: str = ""

    @property
    def column(self) -> str:
        """The signal's name in :class:`~study.logs.readers.RawLog` (``topic:field``)."""
        return bag_column(self.topic, self.field)


def bag_column(topic: str, field: str) -> str:
    """The signal name of a topic's field: ``/imu/data:linear_acceleration.y`` (ROS names have
    no colon)."""
    return f"{topic}:{field}"


def _shown(names: Sequence[str]) -> str:
    return ", ".join(names[:_SHOWN]) + (" ..." if len(names) > _SHOWN else "")


def _leaves(fielddefs: dict, msgtype: str, prefix: str = "") -> list[str]:
    """The numeric leaf fields of a message type as paths (arrays as ``name[0..n-1]``)."""
    from rosbags.interfaces import Nodetype

    out: list[str] = []
    for name, (kind, desc) in fielddefs[msgtype][1]:
        path = f"{prefix}{name}"
        if kind == Nodetype.NAME:
            out += _leaves(fielddefs, desc, path + ".")
        elif kind == Nodetype.BASE:
            if desc[0] in _NUMERIC:
                out.append(path)
        else:  # ARRAY (fixed size) or SEQUENCE
            (ekind, edesc), size = desc
            count = f"0..{size - 1}" if kind == Nodetype.ARRAY else "i"
            if ekind == Nodetype.BASE and edesc[0] in _NUMERIC:
                out.append(f"{path}[{count}]")
            elif ekind == Nodetype.NAME:
                out += _leaves(fielddefs, edesc, f"{path}[{count}].")
    return out


def _getter(fielddefs: dict, msgtype: str, want: BagField, bag: Path
            ) -> Callable[[Any], float]:
    """A function message -> value of ``want.field``, checked against the type definitions.

    Raises
    ------
    LogError
        The path names no numeric field of the message (the message lists its fields).
    """
    from rosbags.interfaces import Nodetype

    def unknown(why: str) -> LogError:
        fields = _leaves(fielddefs, msgtype)
        close = difflib.get_close_matches(want.field, fields, n=3)
        hint = f" (close: {', '.join(close)})" if close else ""
        what = f" for {want.key}" if want.key else ""
        return LogError(f"{bag}: field {want.field!r}{what} not in topic {want.topic!r} "
                        f"({msgtype}): {why}{hint}. Its fields: {_shown(fields)}")

    steps: list[str | int] = []
    current: str | None = msgtype  # the message type the next name is looked up in
    kind_desc: Any = None  # the node of the last step
    parts = want.field.split(".")
    for n, part in enumerate(parts):
        m = _TOKEN.match(part)
        if m is None:
            raise unknown(f"{part!r} is not a field name")
        name, indices = m.group(1), [int(i) for i in re.findall(r"\d+", m.group(2))]
        if current is None:
            raise unknown(f"{'.'.join(parts[:n])} has no fields")
        fields = dict(fielddefs[current][1])
        if name not in fields:
            raise unknown(f"{current} has no field {name!r} (it has "
                          f"{', '.join(fields) or 'none'})")
        steps.append(name)
        kind_desc = fields[name]
        for index in indices:
            kind, desc = kind_desc
            if kind not in (Nodetype.ARRAY, Nodetype.SEQUENCE):
                raise unknown(f"{name} is not an array")
            elem, size = desc
            if kind == Nodetype.ARRAY and index >= size:
                raise unknown(f"{name} has {size} elements, index {index} is beyond")
            steps.append(index)
            kind_desc = elem
        kind, desc = kind_desc
        current = desc if kind == Nodetype.NAME else None
    kind, desc = kind_desc
    if kind == Nodetype.NAME:
        raise unknown(f"{want.field} is a message ({desc}), not a number")
    if kind != Nodetype.BASE:
        raise unknown(f"{want.field} is an array: give an index, e.g. {want.field}[0]")
    if desc[0] not in _NUMERIC:
        raise unknown(f"{want.field} is a {desc[0]}, not a number")

    def get(msg: Any) -> float:
        value = msg
        for step in steps:
            if isinstance(step, int):
                if step >= len(value):  # a sequence shorter in this message: no measurement
                    return float("nan")
                value = value[step]
            else:
                value = getattr(value, step)
        return float(value)

    return get


def _has_header(fielddefs: dict, msgtype: str) -> bool:
    from rosbags.interfaces import Nodetype

    kind, desc = dict(fielddefs[msgtype][1]).get("header", (None, None))
    return kind == Nodetype.NAME and desc == "std_msgs/msg/Header"


def _stamp_ns(msg: Any) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@contextmanager
def _open(path: Path) -> Iterator[Any]:
    """An open ``rosbags`` ``AnyReader`` of the bag, closed on leaving.

    Raises
    ------
    LogError
        ``rosbags`` is not installed, or the bag cannot be opened.
    """
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise LogError(f"{path}: reading ROS bags needs the rosbags package (pip install "
                       "'lateral-velocity-toolkit[logs]' or pip install rosbags)") from None
    try:
        # Bags without type definitions (ROS 2 before Iron): the standard types.
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as exc:  # rosbags raises several types for a damaged or foreign file
        raise LogError(f"{path}: not a readable ROS bag ({exc})") from None
    try:
        yield reader
    finally:
        reader.close()


@dataclass
class _Topic:
    """What is collected of one topic while the bag is read."""

    msgtype: str
    header: bool
    getters: dict[str, Callable[[Any], float]]
    received: list[int]
    stamps: list[int]
    values: dict[str, list[float]]


def read_bag(path: Path, fields: Sequence[BagField]
             ) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], tuple[str, ...]]:
    """Read the fields a map asks for from a ROS 1 or ROS 2 bag.

    Parameters
    ----------
    path : Path
        A ROS 2 bag folder (``metadata.yaml``), a ``.mcap`` or ``.db3`` file, or a ROS 1
        ``.bag`` file.
    fields : sequence of BagField
        Topic fields to read (no other message is deserialised).

    Returns
    -------
    signals : dict
        ``topic:field`` -> (values in the message's unit, time stamps [s] from the bag's
        start), in the order recorded.
    notes : tuple of str
        Which time stamps each topic has (header stamp or bag receive time), and the bag's
        start time.

    Raises
    ------
    LogError
        Not a readable bag; no fields asked for (the map names columns); an unknown topic
        (the message lists the bag's topics) or field (it lists the message's fields); a topic
        without messages or with several message types.
    """
    with _open(path) as reader:
        topics = reader.topics
        listing = _shown([f"{t} ({info.msgtype})" for t, info in sorted(topics.items())])
        if not fields:
            raise LogError(f"{path}: a ROS bag has topics, not columns, but the map names "
                           "columns: give each channel topic and field, e.g. ay = {topic = "
                           "\"/imu/data\", field = \"linear_acceleration.y\", unit = "
                           f"\"m/s^2\"}}. The bag's topics: {listing}")
        fielddefs = reader.typestore.fielddefs
        wanted: dict[str, _Topic] = {}
        for want in fields:
            info = topics.get(want.topic)
            what = f" for {want.key}" if want.key else ""
            if info is None:
                close = difflib.get_close_matches(want.topic, list(topics), n=3)
                hint = f" (close: {', '.join(close)})" if close else ""
                raise LogError(f"{path}: topic {want.topic!r}{what} not in the bag{hint}. The "
                               f"bag has {len(topics)} topics: {listing}")
            if info.msgtype is None:
                raise LogError(f"{path}: topic {want.topic!r}{what} carries several message "
                               "types; which one is meant cannot be told")
            if info.msgcount == 0:
                raise LogError(f"{path}: topic {want.topic!r}{what} has no messages")
            topic = wanted.get(want.topic)
            if topic is None:
                topic = wanted[want.topic] = _Topic(
                    info.msgtype, _has_header(fielddefs, info.msgtype), {}, [], [], {})
            topic.getters[want.field] = _getter(fielddefs, info.msgtype, want, path)
            topic.values[want.field] = []
        connections = [c for c in reader.connections if c.topic in wanted]
        try:
            for conn, received, data in reader.messages(connections=connections):
                topic = wanted[conn.topic]
                msg = reader.deserialize(data, conn.msgtype)
                topic.received.append(received)
                if topic.header:
                    topic.stamps.append(_stamp_ns(msg))
                for name, get in topic.getters.items():
                    topic.values[name].append(get(msg))
        except LogError:
            raise
        except Exception as exc:  # a damaged message or chunk
            raise LogError(f"{path}: cannot read the bag's messages ({exc})") from None
        start = int(reader.start_time)
    signals: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    by_header, by_receipt, zero = [], [], []
    for name, topic in wanted.items():
        ns = np.asarray(topic.received, dtype=np.int64)
        if topic.header and any(topic.stamps):
            ns = np.asarray(topic.stamps, dtype=np.int64)
            by_header.append(name)
        elif topic.header:
            zero.append(name)
        else:
            by_receipt.append(f"{name} ({topic.msgtype})")
        t = (ns - start) / 1e9  # integer nanoseconds first: no rounding of the epoch
        for field, values in topic.values.items():
            signals[bag_column(name, field)] = (np.asarray(values, dtype=float), t)
    parts = []
    if by_header:
        parts.append(f"header stamps for {', '.join(by_header)}")
    if by_receipt:
        parts.append(f"the bag's receive time for {', '.join(by_receipt)} (no header)")
    if zero:
        parts.append(f"the bag's receive time for {', '.join(zero)} (header stamps all zero)")
    note = (f"time stamps: {'; '.join(parts)}; in seconds from the bag's start "
            f"({start // 1_000_000_000}.{start % 1_000_000_000:09d} s Unix time)")
    return signals, (note,)
