"""Which estimators a study runs, and the unit of work: one estimator on one stream.

An :class:`EstimatorEntry` is a name, a class and the constructor's keyword arguments; it is
picklable (the class travels by reference), so a task runs the same in this process, in a local
worker process or on a Dask worker. Estimators that learn (``tags.needs_fit``) are used as
shipped: nothing here calls ``fit``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from vehicle.channels import SENSOR_NAMES
from vehicle.config import ConfigError

#: Parameters filled in from the study when an estimator has them and the study leaves them
#: out: the estimators model the same car and sensor set that is simulated.
STUDY_DEFAULTS = ("vehicle", "sensor_spec")
#: Samples of the untimed warm-up run before the timed one.
WARM_SAMPLES = 50
#: Samples of the timed run of an estimator whose estimate comes from the step loop (20 s).
TIMED_SAMPLES = 4000


@dataclass(frozen=True)
class EstimatorEntry:
    """One estimator of a study.

    Parameters
    ----------
    name : str
        Name in the report (the registry name for registered estimators).
    cls : type
        The :class:`estimators.base.Estimator` subclass.
    params : dict
        Constructor keyword arguments.
    """

    name: str
    cls: type
    params: dict[str, Any] = field(default_factory=dict)

    def build(self):
        """A new estimator instance."""
        return self.cls(**self.params)

    @property
    def description(self) -> str:
        """First line of the class docstring."""
        doc = (self.cls.__doc__ or "").strip().splitlines()
        return doc[0].strip() if doc else ""



#: Names of the count of learned parameters, as an attribute or a key of the provenance.
PARAMETER_COUNT_NAMES = ("parameter_count", "n_parameters", "num_parameters")


def parameter_count(obj: Any) -> int | None:
    """Number of learned parameters where a class or instance tells it, else None.

    Looks for an attribute (or no-argument method) named as in :data:`PARAMETER_COUNT_NAMES`,
    then, for an instance, for such a key in :func:`estimator_provenance`.
    """
    for attr in PARAMETER_COUNT_NAMES:
        value = getattr(obj, attr, None)
        if callable(value):
            try:
                value = value()
            except Exception:
                continue
        if isinstance(value, int | np.integer) and not isinstance(value, bool):
            return int(value)
    if not isinstance(obj, type):
        info = estimator_provenance(obj)
        for key in PARAMETER_COUNT_NAMES:
            if isinstance(info.get(key), int | np.integer):
                return int(info[key])
    return None


#: Methods an estimator may have that describe its origin (checkpoint hash, training data).
PROVENANCE_METHODS = ("provenance", "info")


def estimator_provenance(est: Any) -> dict[str, Any]:
    """What an estimator says about its origin (e.g. a checkpoint hash), if it says anything.

    Read generically: the first of :data:`PROVENANCE_METHODS` the object has, called without
    arguments, if it returns a mapping; anything else is skipped.
    """
    for name in PROVENANCE_METHODS:
        fn = getattr(est, name, None)
        if not callable(fn):
            continue
        try:
            out = fn()
        except Exception as exc:  # provenance must never stop a study
            return {"provenance_error": f"{type(exc).__name__}: {exc}"}
        if isinstance(out, Mapping):
            return dict(out)
    return {}


def select_estimators(
    names: Sequence[str] | None,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    channels: Iterable[str] = SENSOR_NAMES,
    study_defaults: Mapping[str, Any] | None = None,
    classes: Mapping[str, type] | None = None,
) -> tuple[list[EstimatorEntry], dict[str, str]]:
    """Resolve estimator names into entries.

    Parameters
    ----------
    names : sequence of str or None
        Estimators to run; None means every registered one (and every one in ``classes``)
        whose required channels are all in ``channels``.
    params : mapping, optional
        Name -> constructor keyword arguments.
    channels : iterable of str
        Sensor channels the streams carry.
    study_defaults : mapping, optional
        Values for :data:`STUDY_DEFAULTS` parameters the estimator has and ``params`` omits.
    classes : mapping, optional
        Extra name -> class, used before the registry (estimators injected without entry
        points, e.g. in tests).

    Returns
    -------
    entries : list of EstimatorEntry
    skipped : dict
        Name -> why it was not selected (only when ``names`` is None).

    Raises
    ------
    ConfigError
        An explicitly named estimator is unknown, cannot be imported, or needs a channel the
        streams lack.
    """
    from estimators.registry import UnknownEstimatorError, available, get_class

    params = params or {}
    classes = dict(classes or {})
    defaults = dict(study_defaults or {})
    have = set(channels)
    explicit = names is not None
    todo = list(names) if explicit else sorted(set(available()) | set(classes))
    entries, skipped = [], {}
    for name in todo:
        try:
            cls = classes[name] if name in classes else get_class(name)
        except UnknownEstimatorError as exc:
            raise ConfigError(f"estimators: {exc}") from None
        except Exception as exc:  # e.g. an optional dependency (torch) is not installed
            if explicit:
                raise ConfigError(f"estimators: {name!r} cannot be loaded: "
                                  f"{type(exc).__name__}: {exc}") from None
            skipped[name] = f"cannot be loaded ({type(exc).__name__}: {exc})"
            continue
        kw = dict(params.get(name, {}))
        accepted = cls._param_names() if hasattr(cls, "_param_names") else []
        for key in STUDY_DEFAULTS:
            if key in accepted and key not in kw and key in defaults:
                kw[key] = defaults[key]
        entry = EstimatorEntry(name=name, cls=cls, params=kw)
        try:
            # From an instance: an estimator may derive its channels from its parameters
            # (e.g. a checkpoint's inputs).
            required = tuple(entry.build().required_channels)
        except Exception as exc:
            if explicit:  # asked for by name: its failure is reported in each of its cells
                entries.append(entry)
                continue
            skipped[name] = f"cannot be built ({type(exc).__name__}: {exc})"
            continue
        missing = [c for c in required if c not in have]
        if missing:
            if explicit:
                raise ConfigError(f"estimators: {name!r} needs channel(s) {missing} that the "
                                  "streams lack")
            skipped[name] = f"needs channel(s) {missing} that the streams lack"
            continue
        entries.append(entry)
    return entries, skipped


# --- the unit of work ---------------------------------------------------------------------
def _has_nis(est: Any) -> bool:
    """Whether an estimator exposes the NIS of its last step (filterpy's ``nis_``)."""
    return hasattr(est, "nis_") and hasattr(est, "nis_dof_")


def _step_loop(est: Any, stream: pd.DataFrame) -> pd.DataFrame:
    """The estimate from the public ``step`` loop, with the NIS and its dof of every step."""
    cols = ["t", *est.required_channels]
    rows = stream[cols].to_numpy(dtype=float).tolist()
    out = np.empty((len(rows), len(est.outputs) + 2))
    est.reset()
    for k, row in enumerate(rows):
        res = est.step(dict(zip(cols, row, strict=True)))
        out[k, :-2] = [res[o] for o in est.outputs]
        out[k, -2] = est.nis_
        out[k, -1] = est.nis_dof_
    frame = pd.DataFrame(out, columns=[*est.outputs, "nis", "nis_dof"])
    frame.insert(0, "t", stream["t"].to_numpy(dtype=float))
    return frame


def estimate_task(entry: EstimatorEntry, stream: pd.DataFrame) -> dict[str, Any]:
    """Run one estimator over one stream, timed; failures come back as results.

    Parameters
    ----------
    entry : EstimatorEntry
        The estimator.
    stream : DataFrame
        Column ``t`` and the sensor channels (no truth).

    Returns
    -------
    dict
        ``frame`` (DataFrame: ``t``, the outputs, ``nis``/``nis_dof`` where available) or None,
        ``us_per_step`` (wall time of ``run`` per sample [µs], on the first
        :data:`TIMED_SAMPLES` samples for estimators with a NIS), ``error`` (None or the
        message), ``provenance`` (see :func:`estimator_provenance`).
    """
    result: dict[str, Any] = {"frame": None, "us_per_step": math.nan, "error": None,
                              "provenance": {}}
    try:
        est = entry.build()
        result["provenance"] = estimator_provenance(est)
        # One-time set-up (building and loading a compiled model, first pandas calls) is not
        # per-step cost: run a short head of the stream once before the timed run.
        est.run(stream.iloc[:WARM_SAMPLES])
        nis = _has_nis(est)
        # With a NIS to record, the estimate comes from the step loop (equal to run() by the
        # interface's contract) and run() is timed on a head of the stream only, which halves
        # the cost of the Kalman filters' cells.
        timed = stream.iloc[:TIMED_SAMPLES] if nis else stream
        start = time.perf_counter()
        frame = est.run(timed)
        elapsed = time.perf_counter() - start
        result["us_per_step"] = elapsed / max(len(timed), 1) * 1e6
        if nis:
            frame = _step_loop(est, stream)
        if "vy" not in frame.columns or len(frame) != len(stream):
            raise RuntimeError(f"run() returned columns {list(frame.columns)} and {len(frame)} "
                               f"rows for a stream of {len(stream)} samples")
        vy = frame["vy"].to_numpy(dtype=float)
        bad = ~np.isfinite(vy)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise FloatingPointError(
                f"non-finite vy ({vy[k]!r}) from t = {frame['t'].iloc[k]:.3f} s, in "
                f"{int(bad.sum())} of {len(vy)} samples")
        result["frame"] = frame.reset_index(drop=True)
    except Exception as exc:  # reported in the estimator's cells; the study goes on
        result["error"] = f"{type(exc).__name__}: {exc}"
        result["frame"] = None
    return result
