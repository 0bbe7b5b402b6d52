"""Declared parameter constraints of estimators (scikit-learn's ``_parameter_constraints``).

Every estimator class lists, in one class-level dict ``_parameter_constraints``, a constraint per
constructor parameter. :meth:`estimators.base.Estimator.validate_params` checks them all before
any work (``reset`` and ``fit`` call it first), so a bad value fails with one line that names the
estimator, the parameter, what is expected and what was given::

    SlidingModeObserver: parameter 'pole_factor' must be a float in (0, inf), got -2

>>> from estimators.validation import Interval, Nullable, Tuple
>>> Interval(0, None, closed="neither").describe()
'a float in (0, inf)'
>>> Nullable(Tuple(3, Interval(0, None))).describe()
'None or a sequence of 3 items, each a float in [0, inf)'

Each constraint also offers :meth:`Constraint.invalid_values` (a few values it rejects, used by
the conformance check) and :meth:`Constraint.example` (one value it accepts), and
:func:`invalid_strategy` turns a constraint into a hypothesis strategy of rejected values.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from estimators.checkpoint_io import file_sha256
from vehicle.config import to_mapping

Closed = Literal["both", "left", "right", "neither"]


class InvalidParameterError(ValueError):
    """A constructor parameter of an estimator is out of its declared range or of the wrong type."""


class UnknownParameterError(InvalidParameterError, TypeError):
    """A keyword that the estimator's constructor does not take (also a ``TypeError``, as Python
    raises for an unexpected keyword argument)."""


def _owner_name(owner: object) -> str:
    if owner is None:
        return ""
    if isinstance(owner, str):
        return owner
    return owner.__name__ if isinstance(owner, type) else type(owner).__name__


class Constraint:
    """What one parameter may be. Subclasses define the four methods below."""

    def is_satisfied_by(self, value: Any) -> bool:
        """Whether ``value`` is allowed."""
        raise NotImplementedError

    def describe(self) -> str:
        """The allowed values in words, e.g. ``'a float in (0, inf)'`` (used in errors and docs)."""
        raise NotImplementedError

    def invalid_values(self) -> tuple[Any, ...]:
        """A few values this constraint rejects (for property tests and ``check_estimator``)."""
        raise NotImplementedError

    def example(self) -> Any:
        """One value this constraint accepts."""
        raise NotImplementedError

    def check(self, name: str, value: Any, owner: object = None) -> None:
        """Raise :class:`InvalidParameterError` unless ``value`` is allowed.

        Parameters
        ----------
        name : str
            The parameter's name (quoted in the message).
        value : object
            The value given.
        owner : str or type or object, optional
            The estimator (class, instance or name) the message starts with.
        """
        if not self.is_satisfied_by(value):
            prefix = _owner_name(owner)
            prefix = f"{prefix}: " if prefix else ""
            raise InvalidParameterError(
                f"{prefix}parameter {name!r} must be {self.describe()}, got {_short_repr(value)}"
            )

    def __repr__(self) -> str:
        return f"<{type(self).__name__}: {self.describe()}>"


def _short_repr(value: Any) -> str:
    text = repr(value)
    # Keep the message on one line and short (an array's repr spans lines).
    text = " ".join(text.split())
    return text if len(text) <= 80 else text[:77] + "..."


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)


class Interval(Constraint):
    """A real number (``type=float``; ints are accepted) or an integer (``type=int``) in a range.

    Parameters
    ----------
    low, high : float or None
        Bounds; ``None`` is unbounded (``-inf`` / ``inf``, never included).
    closed : {"both", "left", "right", "neither"}
        Which bounds belong to the interval.
    type : {float, int}
        ``int`` rejects non-integers (and ``bool`` is never a number here).

    NaN is never in an interval. ``inf`` is only when ``high=math.inf`` and that end is closed.
    """

    def __init__(self, low: float | None, high: float | None, *, closed: Closed = "both",
                 type: type = float) -> None:  # noqa: A002 - scikit-learn's name
        if closed not in ("both", "left", "right", "neither"):
            raise ValueError(f"closed must be 'both', 'left', 'right' or 'neither', got {closed!r}")
        if type not in (float, int):
            raise ValueError(f"type must be float or int, got {type!r}")
        if low is not None and high is not None and low > high:
            raise ValueError(f"empty interval: low {low!r} > high {high!r}")
        self.low = low
        self.high = high
        self.closed = closed
        self.type = type

    def _low_closed(self) -> bool:
        return self.low is not None and self.closed in ("both", "left")

    def _high_closed(self) -> bool:
        return self.high is not None and self.closed in ("both", "right")

    def is_satisfied_by(self, value: Any) -> bool:
        if not (_is_int(value) if self.type is int else _is_real(value)):
            return False
        v = float(value)
        if math.isnan(v):
            return False
        lo = -math.inf if self.low is None else self.low
        hi = math.inf if self.high is None else self.high
        above = v >= lo if self._low_closed() else v > lo
        below = v <= hi if self._high_closed() else v < hi
        return above and below

    def describe(self) -> str:
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        left = "[" if self._low_closed() else "("
        right = "]" if self._high_closed() else ")"
        kind = "an int" if self.type is int else "a float"
        return f"{kind} in {left}{lo}, {hi}{right}"

    def invalid_values(self) -> tuple[Any, ...]:
        out: list[Any] = ["1.0", True]
        if self.type is float:
            out.append(math.nan)
        if self.low is not None and math.isfinite(self.low):
            out.append(self.low - 1)
            if not self._low_closed():
                out.append(self.type(self.low))
        if self.high is not None and math.isfinite(self.high):
            out.append(self.high + 1)
            if not self._high_closed():
                out.append(self.type(self.high))
        if self.high is None or not self._high_closed():
            out.append(math.inf)
        if self.type is int:
            half = float(self.example()) + 0.5
            out.append(half)
        return tuple(v for v in out if not self.is_satisfied_by(v))

    def example(self) -> Any:
        lo = self.low if self.low is not None else (self.high - 1 if self.high is not None
                                                    else 0.0)
        hi = self.high if self.high is not None else lo + 2
        mid = 0.5 * (lo + hi)
        if self.type is int:
            for cand in (math.ceil(mid), math.floor(mid), math.ceil(lo), math.floor(hi)):
                if self.is_satisfied_by(int(cand)):
                    return int(cand)
            raise ValueError(f"no integer in {self.describe()}")
        return float(mid)


class Options(Constraint):
    """One of a fixed set of values (compared with ``==``)."""

    def __init__(self, values: Sequence[Any]) -> None:
        self.values = tuple(values)

    def is_satisfied_by(self, value: Any) -> bool:
        try:
            return any(value == v and type(value) is type(v) for v in self.values) or (
                isinstance(value, str) and value in self.values)
        except (TypeError, ValueError):  # e.g. an array compared with a string
            return False

    def describe(self) -> str:
        return "one of " + ", ".join(repr(v) for v in self.values)

    def invalid_values(self) -> tuple[Any, ...]:
        return tuple(v for v in ("not-an-option", 12345, object())
                     if not self.is_satisfied_by(v))

    def example(self) -> Any:
        return self.values[0]


class InstanceOf(Constraint):
    """An instance of one of the given types (``bool`` never counts as ``int`` or ``float``)."""

    _NAMES = {os.PathLike: "path", str: "str", bool: "bool", int: "int", float: "float",
              tuple: "tuple", list: "list", dict: "dict", Mapping: "mapping"}

    def __init__(self, *types: type) -> None:
        if not types:
            raise ValueError("InstanceOf needs at least one type")
        self.types = types

    def is_satisfied_by(self, value: Any) -> bool:
        if isinstance(value, bool | np.bool_) and not any(
                t in (bool, np.bool_) for t in self.types):
            return False
        return isinstance(value, self.types)

    def describe(self) -> str:
        names = [self._NAMES.get(t, t.__name__) for t in self.types]
        return "a " + " or ".join(names)

    def invalid_values(self) -> tuple[Any, ...]:
        return tuple(v for v in (object(), 12345, "text", 1.5, None)
                     if not self.is_satisfied_by(v))

    def example(self) -> Any:
        for cand in ("text", 1.0, 1, True, (), [], {}):
            if self.is_satisfied_by(cand):
                return cand
        raise ValueError(f"no example for {self.describe()}")


def Boolean() -> InstanceOf:  # noqa: N802 - reads like the other constraint constructors
    """``True`` or ``False`` (NumPy booleans too)."""
    return InstanceOf(bool, np.bool_)


def _is_sequence(value: Any) -> bool:
    if isinstance(value, np.ndarray):
        return value.ndim == 1
    return isinstance(value, Sequence) and not isinstance(value, str | bytes)


class Tuple(Constraint):
    """A sequence (tuple, list or 1-D array) of exactly ``n`` items, each checked by ``inner``."""

    def __init__(self, n: int, inner: Constraint) -> None:
        if n < 1:
            raise ValueError(f"Tuple needs n >= 1, got {n!r}")
        self.n = n
        self.inner = inner

    def is_satisfied_by(self, value: Any) -> bool:
        return (_is_sequence(value) and len(value) == self.n
                and all(self.inner.is_satisfied_by(v) for v in value))

    def describe(self) -> str:
        return f"a sequence of {self.n} items, each {self.inner.describe()}"

    def invalid_values(self) -> tuple[Any, ...]:
        ok = self.inner.example()
        out: list[Any] = [ok, "abc", (ok,) * (self.n + 1)]
        if self.n > 1:
            out.append((ok,) * (self.n - 1))
        for bad in self.inner.invalid_values()[:3]:
            out.append((bad,) + (ok,) * (self.n - 1))
            out.append((ok,) * (self.n - 1) + (bad,))
        return tuple(v for v in out if not self.is_satisfied_by(v))

    def example(self) -> Any:
        return (self.inner.example(),) * self.n


class SequenceOf(Constraint):
    """A sequence of at least ``min_len`` items, each checked by ``inner``."""

    def __init__(self, inner: Constraint, *, min_len: int = 1) -> None:
        self.inner = inner
        self.min_len = min_len

    def is_satisfied_by(self, value: Any) -> bool:
        return (_is_sequence(value) and len(value) >= self.min_len
                and all(self.inner.is_satisfied_by(v) for v in value))

    def describe(self) -> str:
        return f"a sequence of at least {self.min_len} items, each {self.inner.describe()}"

    def invalid_values(self) -> tuple[Any, ...]:
        ok = self.inner.example()
        out: list[Any] = [(ok,) * max(self.min_len - 1, 0), 12345]
        rest = (ok,) * max(self.min_len - 1, 0)
        out += [(bad, *rest) for bad in self.inner.invalid_values()[:2]]
        return tuple(v for v in out if not self.is_satisfied_by(v))

    def example(self) -> Any:
        return (self.inner.example(),) * self.min_len


class AnyOf(Constraint):
    """Satisfied when any of the given constraints is."""

    def __init__(self, *constraints: Constraint) -> None:
        if not constraints:
            raise ValueError("AnyOf needs at least one constraint")
        self.constraints = constraints

    def is_satisfied_by(self, value: Any) -> bool:
        return any(c.is_satisfied_by(value) for c in self.constraints)

    def describe(self) -> str:
        return " or ".join(c.describe() for c in self.constraints)

    def invalid_values(self) -> tuple[Any, ...]:
        cands = [v for c in self.constraints for v in c.invalid_values()]
        return tuple(v for v in cands if not self.is_satisfied_by(v))

    def example(self) -> Any:
        return self.constraints[0].example()


class Nullable(Constraint):
    """``None``, or a value satisfying ``inner``."""

    def __init__(self, inner: Constraint) -> None:
        self.inner = inner

    def is_satisfied_by(self, value: Any) -> bool:
        return value is None or self.inner.is_satisfied_by(value)

    def describe(self) -> str:
        return f"None or {self.inner.describe()}"

    def invalid_values(self) -> tuple[Any, ...]:
        return tuple(v for v in self.inner.invalid_values() if v is not None)

    def example(self) -> Any:
        return None


def PathLike() -> InstanceOf:  # noqa: N802 - reads like the other constraint constructors
    """A ``str`` or ``os.PathLike`` (a preset name or a file path)."""
    return InstanceOf(str, os.PathLike)


class FileParameter(Constraint):
    """A parameter that names a file of one kind: the estimator's declared input file.

    It accepts what such a parameter takes: a shipped name or a path (``str`` or
    ``os.PathLike``), or the object the file loads into (``loaded``). The declaration is the
    contract with whoever runs the estimator: the study fills its ``estimator_vehicle`` into
    every parameter declared ``kind="vehicle"`` (and its sensor file into ``"sensor_spec"``),
    whatever the parameter's name, and :meth:`estimators.base.Estimator.identity` hashes what
    :meth:`contents` gives, so that editing the file invalidates cached estimates.

    Parameters
    ----------
    kind : str
        What the file is: ``"vehicle"`` (single-track parameters), ``"noise"`` (a filter
        tuning), ``"checkpoint"`` (a learned model), ``"sensor_spec"``, or a plug-in's own.
    load : callable, optional
        Name, path or loaded object -> the validated object (e.g.
        :func:`estimators.params.load_single_track`); its fields are the file's identity,
        so a reformatted file (a comment, key order) keeps its cached estimates.
    loaded : type or tuple of type
        Types of the already-loaded object the parameter also accepts.
    files : callable, optional
        Name or path -> the paths of the files it stands for (a checkpoint's weights and
        metadata); their bytes are the identity. Without ``load`` and ``files`` the identity
        is the bytes of the named file.

    >>> FileParameter("checkpoint").describe()
    'a checkpoint file (a shipped name or a path)'
    """

    def __init__(self, kind: str, *, load: Callable[[Any], Any] | None = None,
                 loaded: type | tuple[type, ...] = (),
                 files: Callable[[Any], Sequence[os.PathLike | str]] | None = None) -> None:
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"FileParameter: kind must be a non-empty str, got {kind!r}")
        if load is not None and files is not None:
            raise ValueError("FileParameter: give load or files, not both")
        self.kind = kind
        self.load = load
        self.loaded = loaded if isinstance(loaded, tuple) else (loaded,)
        self.files = files

    def is_satisfied_by(self, value: Any) -> bool:
        return isinstance(value, (str, os.PathLike, *self.loaded))

    def describe(self) -> str:
        text = f"a {self.kind} file (a shipped name or a path)"
        return text + "".join(f" or a {t.__name__}" for t in self.loaded)

    def invalid_values(self) -> tuple[Any, ...]:
        return tuple(v for v in (object(), 12345, 1.5, None) if not self.is_satisfied_by(v))

    def example(self) -> Any:
        return "text"

    def contents(self, value: Any) -> Any:
        """What ``value`` stands for, JSON-able: the identity of the file it names.

        Returns
        -------
        object
            The loaded object's fields (with ``load``, or a ``loaded`` object), else
            ``{file name: SHA-256}`` of the named file(s).

        Raises
        ------
        Exception
            Whatever the loader raises for a file that does not load (unknown name, bad
            field): the estimator fails with that message where it is used.
        """
        if isinstance(value, self.loaded) or self.load is not None:
            obj = value if isinstance(value, self.loaded) else self.load(value)
            return to_mapping(obj)
        paths = [Path(p) for p in self.files(value)] if self.files is not None else [Path(value)]
        return {p.name: file_sha256(p) for p in paths if p.is_file()}


def file_parameters(constraints: Mapping[str, Constraint]) -> dict[str, FileParameter]:
    """The parameters declared as files (:class:`FileParameter`, also inside
    :class:`Nullable` or :class:`AnyOf`), by parameter name."""
    out: dict[str, FileParameter] = {}
    for name, constraint in constraints.items():
        found = _find_file(constraint)
        if found is not None:
            out[name] = found
    return out


def _find_file(constraint: Constraint) -> FileParameter | None:
    if isinstance(constraint, FileParameter):
        return constraint
    if isinstance(constraint, Nullable):
        return _find_file(constraint.inner)
    if isinstance(constraint, AnyOf):
        return next((f for c in constraint.constraints if (f := _find_file(c)) is not None),
                    None)
    return None


def validate_parameters(owner: object, constraints: Mapping[str, Constraint],
                        params: Mapping[str, Any]) -> None:
    """Check every parameter in ``params`` that has a constraint.

    Raises
    ------
    InvalidParameterError
        For the first parameter (in ``params`` order) that violates its constraint.
    """
    for name, value in params.items():
        constraint = constraints.get(name)
        if constraint is not None:
            constraint.check(name, value, owner)


def invalid_strategy(constraint: Constraint):
    """A hypothesis strategy drawing values that ``constraint`` rejects (needs hypothesis).

    Beyond :meth:`Constraint.invalid_values` it draws random numbers outside an
    :class:`Interval` (below ``low`` or above ``high``) and puts them inside tuples.
    """
    from hypothesis import strategies as st

    fixed = st.sampled_from(constraint.invalid_values())
    target = constraint.inner if isinstance(constraint, Nullable) else constraint
    if isinstance(target, Interval):
        return st.one_of(fixed, _outside(target, st))
    if isinstance(target, Tuple) and isinstance(target.inner, Interval):
        ok = target.inner.example()
        return st.one_of(fixed, st.builds(
            lambda bad, pos: tuple(bad if i == pos else ok for i in range(target.n)),
            _outside(target.inner, st), st.integers(0, target.n - 1)))
    return fixed


def _outside(iv: Interval, st):
    parts = []
    if iv.low is not None and math.isfinite(iv.low):
        below = st.floats(max_value=iv.low, exclude_max=iv._low_closed(), allow_nan=False)
        # Integers: the closed bound itself is allowed, the open one is not.
        top = math.ceil(iv.low) - 1 if iv._low_closed() else math.floor(iv.low)
        parts.append(below if iv.type is float else st.integers(max_value=top))
    if iv.high is not None and math.isfinite(iv.high):
        above = st.floats(min_value=iv.high, exclude_min=iv._high_closed(), allow_nan=False)
        bottom = math.floor(iv.high) + 1 if iv._high_closed() else math.ceil(iv.high)
        parts.append(above if iv.type is float else st.integers(min_value=bottom))
    parts.append(st.sampled_from(iv.invalid_values()))
    return st.one_of(*parts).filter(lambda v: not iv.is_satisfied_by(v))


__all__ = [
    "AnyOf", "Boolean", "Constraint", "FileParameter", "InstanceOf", "Interval",
    "InvalidParameterError", "Nullable", "Options", "PathLike", "SequenceOf", "Tuple",
    "UnknownParameterError", "file_parameters", "invalid_strategy", "validate_parameters",
]
