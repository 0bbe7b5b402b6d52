"""The :class:`Estimator` interface every lateral-velocity estimator implements.

Conventions (scikit-learn's): ``__init__`` stores its keyword arguments unchanged and does nothing
else; everything learned or built at run time lives in attributes ending in ``_`` that appear only
after :meth:`Estimator.fit` or :meth:`Estimator.reset`; :func:`clone` rebuilds an estimator from
its parameters. Time steps come from the samples' time stamps, never from a constructor constant.
A sample's channel that is missing, NaN or infinite is "no measurement" (the estimator predicts
only); it is never passed on into the estimate.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np
import pandas as pd

from estimators.validation import (
    Constraint,
    FileParameter,
    file_parameters,
    validate_parameters,
)
from vehicle.channels import SENSOR_NAMES, TRUTH_NAMES

#: Output names an estimator may return, with their SI units.
OUTPUT_UNITS: dict[str, str] = {
    "vy": "m/s",  # lateral velocity at the CoG, body frame, +left
    "vx": "m/s",
    "yaw_rate": "rad/s",
    "vy_var": "m^2/s^2",  # variance of the vy estimate
    "mu": "1",  # road friction estimate
    "mu_var": "1",  # variance of the mu estimate
}
#: Diagnostic columns ``run`` adds after the outputs for an estimator with ``tags.gives_nis``:
#: the normalised innovation squared [1] and its degrees of freedom [1] after each sample.
DIAGNOSTIC_COLUMNS: tuple[str, ...] = ("nis", "nis_dof")
#: Non-channel columns a dataset's samples table may carry next to the channels.
BOOKKEEPING_COLUMNS: tuple[str, ...] = ("run_id",)


class NotResetError(RuntimeError):
    """``step`` was called before ``reset`` (or before ``fit`` for an estimator that learns)."""


@dataclass(frozen=True)
class Tags:
    """What an estimator can do, for the study runner and the conformance check.

    Parameters
    ----------
    needs_fit : bool
        ``fit`` must be called on training streams before ``reset``/``step``.
    gives_covariance : bool
        The outputs include ``vy_var``.
    gives_nis : bool
        After each ``step`` :meth:`Estimator.diagnostics` reports ``nis`` (normalised
        innovation squared) and ``nis_dof`` (channels measured at that step).
    run_matches_step_atol, run_matches_step_rtol : float
        How closely ``run`` must equal the ``step`` loop (``|run - step| <= atol + rtol |step|``,
        in the outputs' units) in ``check_estimator``. The defaults mean "to rounding"; an
        estimator whose ``step`` takes a faster, lower-precision path than its batched ``run``
        (e.g. float32 inference in a learned estimator) states its tolerance here, and it is
        documented with the estimator.
    """

    needs_fit: bool = False
    gives_covariance: bool = False
    gives_nis: bool = False
    run_matches_step_atol: float = 1e-12
    run_matches_step_rtol: float = 1e-9

    def __post_init__(self) -> None:
        for name in ("run_matches_step_atol", "run_matches_step_rtol"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 <= value < math.inf):
                raise ValueError(f"Tags: {name} must be a float in [0, inf), got {value!r}")


class Estimator:
    """Base class: a causal estimator of lateral velocity from the sensor channels.

    Subclasses set :attr:`required_channels`, :attr:`outputs`, :attr:`tags` and
    :attr:`_parameter_constraints`, and implement :meth:`_reset` and :meth:`_step`; :meth:`step`
    and :meth:`run` are shared, so ``run`` equals the ``step`` loop by construction. An
    estimator defined by one compiled symbolic step derives from
    :class:`estimators.scan.ScanEstimator` instead, whose ``step`` and ``run`` evaluate that
    one step.

    Optional hooks, with defaults here, that the study runner reads (override as needed):

    - :meth:`info` -- provenance (checkpoint hash, training data, ...), a JSON-able dict;
    - :meth:`file_parameters` -- the parameters declared as files
      (:class:`~estimators.validation.FileParameter`): the study fills its vehicle and sensor
      files into them by kind;
    - :meth:`identity` -- the contents of the files the estimator reads (cache identity); by
      default those of every declared file parameter;
    - :meth:`parameter_count` -- number of learned parameters, or ``None``;
    - :meth:`diagnostics` -- per-step diagnostics after the last ``step``; with
      ``tags.gives_nis`` it holds ``nis`` and ``nis_dof``.
    """

    #: Sensor channels (names from :data:`vehicle.channels.SENSOR_NAMES`) the estimator reads.
    required_channels: ClassVar[tuple[str, ...]] = ()
    #: Output names (keys of :data:`OUTPUT_UNITS`), ``"vy"`` first.
    outputs: ClassVar[tuple[str, ...]] = ("vy",)
    tags: ClassVar[Tags] = Tags()
    #: One constraint (:mod:`estimators.validation`) per constructor parameter, checked by
    #: :meth:`validate_params`; ``check_estimator`` fails on a parameter without one.
    _parameter_constraints: ClassVar[dict[str, Constraint]] = {}

    # --- parameters -----------------------------------------------------------------------
    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [
            n
            for n, p in sig.parameters.items()
            if n != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]

    def get_params(self) -> dict[str, Any]:
        """The constructor's keyword arguments, as stored by ``__init__``."""
        return {name: getattr(self, name) for name in self._param_names()}

    def validate_params(self) -> None:
        """Check every parameter against :attr:`_parameter_constraints`.

        Called first by :meth:`reset`, :meth:`run` and :meth:`fit` (a subclass that overrides
        ``fit`` calls it first too), so a bad value fails before any work.

        Raises
        ------
        estimators.validation.InvalidParameterError
            One line naming the estimator, the parameter, the expected range or type and the
            value given.
        """
        validate_parameters(type(self), self._parameter_constraints, self.get_params())

    @classmethod
    def file_parameters(cls) -> dict[str, FileParameter]:
        """The constructor parameters declared as files, name -> declaration (its ``kind``).

        Read from :attr:`_parameter_constraints`: a parameter whose constraint is a
        :class:`~estimators.validation.FileParameter` (also inside ``Nullable``/``AnyOf``).
        """
        return file_parameters(cls._parameter_constraints)

    # --- optional hooks (defaults) ---------------------------------------------------------
    def info(self) -> dict[str, Any]:
        """Provenance of the estimator beyond its parameters (e.g. a checkpoint's hash).

        Returns
        -------
        dict
            JSON-able; recorded with every estimate and part of its cache identity. Empty by
            default.
        """
        return {}

    def identity(self) -> dict[str, Any]:
        """What the estimator reads beyond its parameters, resolved, so that editing a file it
        names invalidates cached estimates.

        By default the contents of every declared file parameter (:meth:`file_parameters`,
        :meth:`~estimators.validation.FileParameter.contents`: the loaded parameter set where
        the declaration has a loader, else the files' SHA-256), by parameter name; ``None``
        values are left out. A subclass that reads more (a default file chosen when a
        parameter is ``None``, another estimator) adds to ``super().identity()``.

        Returns
        -------
        dict
            JSON-able; part of each estimate's cache key in the study runner.

        Raises
        ------
        Exception
            A declared file that does not load (the loader's message).
        """
        return {name: decl.contents(value) for name, decl in self.file_parameters().items()
                if (value := getattr(self, name)) is not None}

    def parameter_count(self) -> int | None:
        """Number of learned (trained or tuned) parameters, ``None`` if it does not apply."""
        return None

    def diagnostics(self) -> dict[str, float]:
        """Diagnostics of the last :meth:`step` (after :meth:`reset`).

        Returns
        -------
        dict
            With ``tags.gives_nis``: ``nis`` [1] and ``nis_dof`` [1] from the attributes
            ``nis_`` and ``nis_dof_`` the estimator keeps (filterpy's names); empty otherwise.
        """
        if not self.tags.gives_nis:
            return {}
        return {"nis": float(self.nis_), "nis_dof": float(self.nis_dof_)}  # type: ignore[attr-defined]

    def run_columns(self) -> list[str]:
        """The columns :meth:`run` returns: ``t``, the outputs, and with ``tags.gives_nis``
        the :data:`DIAGNOSTIC_COLUMNS`."""
        return ["t", *self.outputs, *(DIAGNOSTIC_COLUMNS if self.tags.gives_nis else ())]

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    # --- life cycle -----------------------------------------------------------------------
    def fit(
        self, streams: Iterable[pd.DataFrame], truths: Iterable[pd.DataFrame] | None = None
    ) -> Self:
        """Learn or tune from training streams with truth; a no-op for estimators that don't.

        Parameters
        ----------
        streams : iterable of DataFrame
            Sensor streams (column ``t`` plus sensor channels).
        truths : iterable of DataFrame, optional
            Matching truth tables (``t`` plus :data:`vehicle.channels.TRUTH_NAMES`).
        """
        self.validate_params()
        return self

    def reset(self) -> Self:
        """Forget any previous stream; the next :meth:`step` starts a new one.

        Validates the parameters first (:meth:`validate_params`).
        """
        self.validate_params()
        self.t_prev_: float | None = None
        self._reset()
        return self

    def step(self, sample: Mapping[str, float]) -> dict[str, float]:
        """Consume one sample and return the estimate at its time stamp.

        Parameters
        ----------
        sample : mapping
            Channel name -> value in SI units, including ``t`` [s]. Missing, NaN or infinite
            channels are treated as "no measurement"; other keys are ignored.

        Returns
        -------
        dict
            Output name -> value (see :attr:`outputs` and :data:`OUTPUT_UNITS`).

        Raises
        ------
        TypeError
            ``sample`` is not a mapping.
        ValueError
            ``sample`` has no ``t``, or ``t`` is not a finite number later than the last one.
        """
        try:
            get = sample.get
            t_raw = sample["t"]
        except AttributeError:
            raise TypeError(f"{type(self).__name__}.step: sample must be a mapping of channel "
                            f"name -> value, got {type(sample).__name__}") from None
        except KeyError:
            raise ValueError(f"{type(self).__name__}.step: sample lacks the time stamp 't' "
                             "[s]") from None
        t = _finite_or_nan(t_raw)
        if t != t:
            raise ValueError(f"{type(self).__name__}.step: sample's 't' must be a finite number "
                             f"[s], got {t_raw!r}")
        z = []
        for name in self.required_channels:  # inlined _finite_or_nan: step is the hot path
            try:
                v = float(get(name, math.nan))
            except (TypeError, ValueError):
                v = math.nan
            z.append(v if v - v == 0.0 else math.nan)  # NaN for NaN and +-inf
        return dict(zip(self.outputs, self._advance(t, tuple(z)), strict=True))

    def run(self, stream: pd.DataFrame) -> pd.DataFrame:
        """Reset, then estimate over a whole stream; equal to the :meth:`step` loop.

        Parameters
        ----------
        stream : DataFrame
            One run: column ``t`` [s] (strictly increasing) and at least
            :attr:`required_channels`. Truth and ``run_id`` columns may be present and are
            ignored (truth never reaches the estimator).

        Returns
        -------
        DataFrame
            Column ``t``, one column per output and, with ``tags.gives_nis``, the columns
            ``nis`` and ``nis_dof`` (:meth:`diagnostics` after each sample's ``step``).

        Raises
        ------
        TypeError, ValueError
            Not a DataFrame, several runs, an unknown column, a missing required channel,
            or time stamps that are not finite and strictly increasing.
        """
        self.validate_params()  # before required_channels, which may read a parameter
        t, z = validate_stream(stream, self.required_channels)
        self.reset()
        nis = self.tags.gives_nis
        columns = [*self.outputs, *DIAGNOSTIC_COLUMNS] if nis else list(self.outputs)
        out = np.empty((len(t), len(columns)))
        advance = self._advance
        n_out = len(self.outputs)
        for k, (tk, zk) in enumerate(zip(t.tolist(), z.tolist(), strict=True)):
            out[k, :n_out] = advance(tk, tuple(zk))
            if nis:
                diag = self.diagnostics()
                out[k, n_out:] = diag["nis"], diag["nis_dof"]
        frame = pd.DataFrame(out, columns=columns)
        frame.insert(0, "t", t)
        return frame

    def _interval(self, t: float) -> float:
        """The interval [s] from the last sample to one at ``t`` (0 on a stream's first).

        Raises
        ------
        NotResetError
            Before :meth:`reset`.
        ValueError
            ``t`` is not finite or not later than the last sample's.
        """
        try:
            t_prev = self.t_prev_
        except AttributeError:
            raise NotResetError(f"{type(self).__name__}: call reset() before step()") from None
        if not math.isfinite(t) or (t_prev is not None and t <= t_prev):
            raise ValueError(
                f"time stamps must be finite and strictly increasing: got t={t!r} after "
                f"t={t_prev!r}"
            )
        return 0.0 if t_prev is None else t - t_prev

    def _advance(self, t: float, z: tuple[float, ...]) -> tuple[float, ...]:
        dt = self._interval(t)
        result = self._step(t, dt, z)
        self.t_prev_ = t
        return result

    # --- to implement ---------------------------------------------------------------------
    def _reset(self) -> None:
        """Set the ``_`` state for a new stream."""

    def _step(self, t: float, dt: float, z: tuple[float, ...]) -> tuple[float, ...]:
        """Advance by ``dt`` [s] (0 on a stream's first sample) with readings ``z``.

        ``z`` holds :attr:`required_channels` in order, NaN where there is no measurement.
        Return the outputs in :attr:`outputs` order.
        """
        raise NotImplementedError


def _finite_or_nan(value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return math.nan
    return v if math.isfinite(v) else math.nan


def clone(estimator: Estimator) -> Estimator:
    """A new, unfitted estimator with the same parameters."""
    return type(estimator)(**estimator.get_params())


_KNOWN_COLUMNS = frozenset(("t", *SENSOR_NAMES, *TRUTH_NAMES, *BOOKKEEPING_COLUMNS))


def validate_stream(
    stream: pd.DataFrame, required: tuple[str, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Check a stream and return its time stamps and required channels as float arrays.

    Non-finite channel values become NaN ("no measurement").

    Returns
    -------
    t : ndarray, shape (n,)
        Time stamps [s].
    z : ndarray, shape (n, len(required))
        Channel values in ``required`` order.
    """
    if not isinstance(stream, pd.DataFrame):
        raise TypeError(
            f"expected a pandas DataFrame with columns t, {', '.join(required)}; got "
            f"{type(stream).__name__}"
        )
    unknown = sorted(str(c) for c in stream.columns if c not in _KNOWN_COLUMNS)
    if unknown:
        raise ValueError(
            f"unknown column(s) {unknown}; streams hold t and the channels of "
            "vehicle.channels (SENSOR_NAMES, TRUTH_NAMES) and run_id"
        )
    missing = [c for c in ("t", *required) if c not in stream.columns]
    if missing:
        raise ValueError(f"stream lacks required column(s) {missing}")
    if "run_id" in stream.columns and stream["run_id"].nunique(dropna=False) > 1:
        raise ValueError("stream holds several runs; split it by run_id first")
    if len(stream) == 0:
        raise ValueError("stream is empty")
    for name in ("t", *required):
        column = stream[name]
        if isinstance(column, pd.DataFrame):
            raise ValueError(f"stream holds {column.shape[1]} columns named {name!r}; expected "
                             "one")
        if not (pd.api.types.is_numeric_dtype(column) or pd.api.types.is_bool_dtype(column)):
            raise TypeError(f"stream column {name!r}: expected numbers in SI units, got dtype "
                            f"{column.dtype} (e.g. {column.iloc[0]!r})")
    t = stream["t"].to_numpy(dtype=float)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("time stamps t must be finite and strictly increasing")
    z = stream.loc[:, list(required)].to_numpy(dtype=float, copy=True)
    z[~np.isfinite(z)] = np.nan
    return t, z
