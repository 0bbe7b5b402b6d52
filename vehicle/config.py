"""Typed, validated configuration: frozen dataclasses built from TOML mappings.

Part of the shared contract between the layers, with :mod:`vehicle.channels` (the channels):
this module is how every *parameter type* of the toolkit is declared and read (``param``
fields with unit and range, :func:`from_mapping` / :func:`to_mapping`, :func:`load_toml`,
:class:`ConfigError`), so ``estimators`` and ``study`` define their own parameter files with
it (``estimators.params``, ``estimators.noise``) without touching the simulator. It imports
nothing of the toolkit (``tests/test_layers.py`` holds it to that and lists it in the
contract the estimators may use).

Every parameter set of the toolkit (vehicle, tyre, powertrain, sensors) is a frozen dataclass
whose fields carry their unit and admissible range in ``dataclasses.field(metadata=...)``.
:func:`from_mapping` builds such a dataclass from a plain mapping (a parsed TOML table),
recursing into nested dataclasses, and rejects unknown keys, missing keys, wrong types and
out-of-range values with a :class:`ConfigError` that names the dotted field path, the expected
unit or range, and the value seen.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def param(
    unit: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    default: Any = dataclasses.MISSING,
    doc: str = "",
) -> Any:
    """Declare a dataclass field with a unit and an admissible range.

    Parameters
    ----------
    unit : str
        SI unit of the field ("1" for dimensionless).
    gt, ge, lt, le : float, optional
        Strict / inclusive bounds. For sequence fields they apply to every element.
    default : optional
        Default value; omitted means the field is required in data files.
    doc : str
        One-line meaning, used in error messages and generated docs.
    """
    meta = {"unit": unit, "gt": gt, "ge": ge, "lt": lt, "le": le, "doc": doc}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, list | dict):
        raise TypeError("use a tuple default for sequence fields")
    return dataclasses.field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any]) -> str:
    parts = []
    for key, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(key) is not None:
            parts.append(f"{sym} {meta[key]}")
    unit = meta.get("unit", "")
    rng = " and ".join(parts) if parts else "any finite value"
    return f"{rng} [{unit}]" if unit else rng


def check_range(path: str, value: float, meta: Mapping[str, Any]) -> None:
    """Raise :class:`ConfigError` if ``value`` is not finite or violates the bounds in ``meta``."""
    ok = math.isfinite(value)
    if ok and meta.get("gt") is not None:
        ok = value > meta["gt"]
    if ok and meta.get("ge") is not None:
        ok = value >= meta["ge"]
    if ok and meta.get("lt") is not None:
        ok = value < meta["lt"]
    if ok and meta.get("le") is not None:
        ok = value <= meta["le"]
    if not ok:
        raise ConfigError(f"{path}: expected {_range_text(meta)}, got {value!r}"
                          f"{_unit_slip_hint(value, meta)}")


#: Unit slips worth naming when a value is out of range: factor, what it would mean.
UNIT_SLIPS: tuple[tuple[float, str], ...] = (
    (1000.0, "x 1000: a k-prefixed unit, e.g. kN/rad for N/rad"),
    (0.001, "/ 1000: mm for m, g for kg"),
    (math.pi / 180.0, "/ 57.3: degrees for radians"),
    (1.0 / 3.6, "/ 3.6: km/h for m/s"),
    (9.80665, "x 9.81: g for m/s^2"),
)


def _within(value: float, meta: Mapping[str, Any]) -> bool:
    return (math.isfinite(value) and (meta.get("gt") is None or value > meta["gt"])
            and (meta.get("ge") is None or value >= meta["ge"])
            and (meta.get("lt") is None or value < meta["lt"])
            and (meta.get("le") is None or value <= meta["le"]))


def _unit_slip_hint(value: float, meta: Mapping[str, Any]) -> str:
    """``"; likely a unit slip: ..."`` where one of :data:`UNIT_SLIPS` puts ``value`` in range."""
    if not math.isfinite(value) or value == 0:
        return ""
    unit = str(meta.get("unit", ""))
    # The slip a unit invites first: degrees for an angle, km/h for a speed, g for an
    # acceleration; then the prefixes.
    first = {"rad": math.pi / 180.0, "rad/s": math.pi / 180.0, "m/s": 1.0 / 3.6,
             "m/s^2": 9.80665}.get(unit)
    for factor, why in sorted(UNIT_SLIPS, key=lambda s: s[0] != first):
        if _within(value * factor, meta):
            return f"; likely a unit slip ({why}: {value * factor:.4g} [{meta.get('unit')}])"
    return ""


def _convert(path: str, tp: Any, value: Any, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected a table, got {value!r}")
        return from_mapping(tp, value, _path=path)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(path, args[0], value, meta)
    if origin is tuple:
        if isinstance(value, str) or not isinstance(value, list | tuple):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        args = typing.get_args(tp)
        elem = args[0] if args else Any
        items = tuple(_convert(f"{path}[{i}]", elem, v, meta) for i, v in enumerate(value))
        return items
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{path}: expected a number {_range_text(meta)}, got {value!r}")
        value = float(value)
        check_range(path, value, meta)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer {_range_text(meta)}, got {value!r}")
        check_range(path, float(value), meta)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        allowed = meta.get("choices")
        if allowed and value not in allowed:
            raise ConfigError(f"{path}: expected one of {allowed}, got {value!r}")
        return value
    return value


def from_mapping(cls: type[T], data: Mapping[str, Any], *, _path: str = "") -> T:
    """Build the frozen dataclass ``cls`` from ``data``, validating every field.

    Raises
    ------
    ConfigError
        On an unknown key, a missing required key, a wrong type or a value out of range; the
        message names the dotted path of the field.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{_path}." if _path else ""
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{prefix}{unknown[0]}: unknown key in {cls.__name__}; known keys: "
            f"{', '.join(sorted(fields))}"
        )
    kwargs = {}
    for name, f in fields.items():
        path = f"{prefix}{name}"
        if name not in data:
            no_default = (
                f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            )
            if no_default:
                unit = f.metadata.get("unit")
                extra = f" [{unit}]" if unit else ""
                raise ConfigError(f"{path}: missing required key{extra}")
            continue
        kwargs[name] = _convert(path, hints[name], data[name], f.metadata)
    try:
        obj = cls(**kwargs)
    except ConfigError as exc:
        # A type that checks itself (e.g. vehicle.road.Road: "road.mu_step_to: ...") names
        # its fields from its own key; nested in a file, name them from the file's root.
        own = _path.rsplit(".", 1)[-1].split("[", 1)[0]
        msg = str(exc)
        if own and _path != own and msg.startswith(own + "."):
            raise ConfigError(f"{_path}.{msg[len(own) + 1:]}") from None
        raise
    post = getattr(obj, "validate", None)
    if callable(post):
        post(prefix)
    return obj


def to_mapping(obj: Any) -> dict[str, Any]:
    """Inverse of :func:`from_mapping`: a plain dict (tuples become lists) for TOML/JSON."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple | list):
            return [conv(x) for x in v]
        return v

    return conv(obj)


def load_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, turning parse errors into :class:`ConfigError` naming the file."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
