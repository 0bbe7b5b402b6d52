"""Which estimators a study runs, and the unit of work: one estimator on one stream.

An :class:`EstimatorEntry` is a name, a class and the constructor's keyword arguments; it is
picklable (the class travels by reference), so a task runs the same in this process, in a local
worker process or on a Dask worker. It is resolved once per run, by :func:`select_estimators`:
what scoring, the cache, provenance and the report need of the estimator (its cache identity,
its ``info()``, its parameter count, the files it declares) is read from it once and kept on
the entry. Estimators that learn (``tags.needs_fit``) are used as shipped: nothing here calls
``fit``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import pandas as pd

from estimators.registry import available, get_class
from estimators.validation import InvalidParameterError
from study.identity import estimator_identity
from study.provenance import estimator_provenance, parameter_count
from vehicle.channels import SENSOR_NAMES
from vehicle.config import ConfigError

#: Kinds of declared file parameters (:class:`estimators.validation.FileParameter`) the study
#: fills in when the estimator's parameters leave them out: the estimators model the same car
#: and sensor set that is simulated. Every parameter declared so gets it, whatever its name.
STUDY_DEFAULTS = ("vehicle", "sensor_spec")
#: Samples of the untimed warm-up run before the timed one.
WARM_SAMPLES = 50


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
    oracle : bool
        Given the plant's own parameters or the cell's truth (labelled "oracle" in the
        report).
    cell_params : dict
        Parameter name -> cell quantity (:data:`CELL_QUANTITIES`) that each cell's own entry
        gives it (a variant's ``"cell.mu"``); empty for an estimator told nothing of the
        cells. An entry with cell parameters but without their values (``params`` leaves
        them out) is the study's placeholder: it names the estimator in the report and never
        runs.
    """

    name: str
    cls: type
    params: dict[str, Any] = field(default_factory=dict)
    oracle: bool = False
    cell_params: dict[str, str] = field(default_factory=dict)

    @property
    def placeholder(self) -> bool:
        """Whether its cell parameters are not given values (it runs only per cell)."""
        return any(p not in self.params for p in self.cell_params)

    def build(self):
        """A new estimator instance."""
        return self.cls(**self.params)

    @property
    def description(self) -> str:
        """First line of the class docstring."""
        doc = (self.cls.__doc__ or "").strip().splitlines()
        return doc[0].strip() if doc else ""

    # --- read once per entry (kept with it, pickled with it to the workers) ----------------
    @cached_property
    def instance(self) -> Any:
        """The entry's own instance, for reading its hooks (tasks build their own to run).

        Raises whatever the constructor raises.
        """
        return self.build()

    def _built(self) -> Any:
        try:
            return self.instance
        except Exception:  # noqa: BLE001 - the estimator fails in its cells with the message
            return None

    @cached_property
    def identity(self) -> dict[str, Any]:
        """Everything its estimates depend on but the stream (:func:`estimator_identity`)."""
        return estimator_identity(self, self._built())

    @cached_property
    def resolved_params(self) -> dict[str, Any]:
        """Every constructor parameter, defaults included (``get_params()``)."""
        est = self._built()
        return est.get_params() if hasattr(est, "get_params") else dict(self.params)

    @cached_property
    def parameter_count(self) -> int | None:
        """Learned parameters (:func:`study.provenance.parameter_count`), or None."""
        est = self._built()
        return None if est is None else parameter_count(est)

    def declared_files(self, kind: str) -> dict[str, tuple[Any, Any]]:
        """Parameter name -> (value, contents) of each parameter declared a file of ``kind``.

        The contents are those of the cache identity (the loaded parameter set for a vehicle
        file, :meth:`estimators.validation.FileParameter.contents`); a file that does not load
        is left out (the estimator fails in its cells with the message).
        """
        decl = self.cls.file_parameters() if hasattr(self.cls, "file_parameters") else {}
        hooks = self.identity.get("identity")
        out = {}
        for name, d in decl.items():
            value = self.resolved_params.get(name)
            if d.kind == kind and value is not None and isinstance(hooks, dict) and (
                    name in hooks):
                out[name] = (value, hooks[name])
        return out

    def __getstate__(self) -> dict[str, Any]:
        # The instance may hold loaded weights: a worker builds its own.
        return {k: v for k, v in self.__dict__.items() if k != "instance"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)


def parse_estimator_names(text: str, option: str = "--estimators", *,
                          known: bool = True) -> list[str]:
    """Split a comma list of estimator names, refusing empty entries and duplicates (and,
    with ``known``, a name not registered: without it, the caller checks the names once it
    knows the study's variants).

    Raises
    ------
    ConfigError
        ``text`` is empty, has an empty entry (``"ekf,,ukf"``) or repeats a name.
    """
    names = [n.strip() for n in text.split(",")]
    if not any(names):
        raise ConfigError(f"{option}: empty list; expected names such as ekf,ukf (see "
                          "`study list`), got " + repr(text))
    if not all(names):
        raise ConfigError(f"{option}: empty name in the list; expected names separated by "
                          f"single commas, got {text!r}")
    if known:
        check_estimator_names(names, option)
    return names


def check_estimator_names(names: Sequence[str], option: str = "estimators",
                          extra: Iterable[str] = ()) -> None:
    """Refuse, before any work, an empty selection, a repeated name and an unknown name.

    Parameters
    ----------
    names : sequence of str
        The selection (registered names, or names in ``extra``).
    option : str
        The option or key named in the message.
    extra : iterable of str
        Names known besides the registry (variants of a study, injected classes).

    Raises
    ------
    ConfigError
    """
    names = list(names)
    if not names:
        raise ConfigError(f"{option}: empty list; expected at least one estimator name (see "
                          "`study list`)")
    seen: set[str] = set()
    dupes = [n for n in names if n in seen or seen.add(n)]
    if dupes:
        raise ConfigError(f"{option}: {dupes[0]!r} is given more than once; expected each "
                          f"estimator once, got {', '.join(names)}")
    known = set(available()) | set(extra)
    unknown = [i for i, n in enumerate(names) if n not in known]
    if unknown:
        i = unknown[0]
        where = option if option.startswith("--") else f"{option}[{i}]"  # a file's key
        raise ConfigError(f"{where}: unknown estimator {names[i]!r}; known estimators: "
                          f"{', '.join(sorted(known))}")


def check_workers(workers: int | None, option: str = "--workers") -> None:
    """Refuse a worker count below 1 (None: the default, CPU cores)."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ConfigError(f"{option}: expected an integer >= 1 (worker processes), got "
                          f"{workers!r}")


#: The truth quantities of a cell that a variant may be given (``params = { p = "cell.mu" }``),
#: each with what it is. Only an oracle variant is given one (:mod:`study.config` refuses the
#: rest): an estimator is never handed the truth unless the report labels it so.
CELL_QUANTITIES = {
    "mu": "the cell's true road friction (the scenario's mu: before a friction step, and "
          "under the left wheels on split friction)",
}
#: Prefix of a cell quantity in a variant's parameters.
CELL_PREFIX = "cell."


@dataclass(frozen=True)
class EstimatorVariant:
    """A labelled estimator configuration of a study (``[estimator_variants.LABEL]``).

    Parameters
    ----------
    estimator : str
        The registered estimator it configures.
    params : dict
        Constructor keyword arguments (over the study's defaults).
    oracle : bool
        Whether it is given the plant's own parameters or the cell's truth (an upper bound,
        labelled as such).
    cell_params : dict
        Parameter name -> cell quantity (a key of :data:`CELL_QUANTITIES`): each cell's
        estimator gets that cell's value (e.g. ``mu_nominal`` the cell's true friction).
    """

    estimator: str
    params: dict[str, Any] = field(default_factory=dict)
    oracle: bool = False
    cell_params: dict[str, str] = field(default_factory=dict)


def _missing_note(missing: Sequence[str]) -> str:
    # The one wording of "skipped: needs channels" everywhere (report, CLI, logs).
    return f"needs channel(s) {', '.join(missing)}, which the streams lack"


def select_estimators(
    names: Sequence[str | EstimatorEntry] | None,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    channels: Iterable[str] = SENSOR_NAMES,
    study_defaults: Mapping[str, Any] | None = None,
    variants: Mapping[str, EstimatorVariant] | None = None,
    cell_values: Mapping[str, float] | None = None,
) -> tuple[list[EstimatorEntry], dict[str, str]]:
    """Resolve an estimator selection into entries: the one selection of the toolkit.

    Parameters
    ----------
    names : sequence of str or EstimatorEntry, or None
        Estimators to run: registered names, variant labels, or ready entries (the way to
        run a class without an entry point, e.g. in tests). None means every registered
        one (and every variant) whose required channels are all in ``channels``.
    params : mapping, optional
        Registered name -> constructor keyword arguments.
    channels : iterable of str
        Sensor channels the streams carry.
    study_defaults : mapping, optional
        File kind (:data:`STUDY_DEFAULTS`) -> value, for every parameter the estimator declares
        a file of that kind (:meth:`estimators.base.Estimator.file_parameters`) and its
        parameters omit.
    variants : mapping, optional
        Label -> :class:`EstimatorVariant`.
    cell_values : mapping, optional
        Cell quantity (:data:`CELL_QUANTITIES`) -> one cell's value, for the variants with
        ``cell_params``; None: their entries leave those parameters out (placeholders, see
        :attr:`EstimatorEntry.placeholder`).

    Returns
    -------
    entries : list of EstimatorEntry
        Resolved: each one's instance, identity and provenance are read here, once.
    skipped : dict
        Name -> why it was not selected (only when ``names`` is None).

    Raises
    ------
    ConfigError
        An explicitly named estimator is empty, repeated, unknown, cannot be imported, or
        needs a channel the streams lack.
    """
    params = params or {}
    variants = dict(variants or {})
    defaults = dict(study_defaults or {})
    have = set(channels)
    explicit = names is not None
    if explicit and all(isinstance(n, EstimatorEntry) for n in names):
        # Ready entries carry their class: nothing to look up; only a name given twice.
        check_estimator_names([n.name for n in names], extra=[n.name for n in names])
        todo: list[str | EstimatorEntry] = list(names)
    elif explicit:
        check_estimator_names([n.name if isinstance(n, EstimatorEntry) else n for n in names],
                              extra=[*variants, *(n.name for n in names
                                                  if isinstance(n, EstimatorEntry))])
        todo: list[str | EstimatorEntry] = list(names)
    else:
        todo = [*sorted(available()), *variants]
    entries, skipped = [], {}
    for item in todo:
        if isinstance(item, EstimatorEntry):
            name, cls, kw, oracle = item.name, item.cls, dict(item.params), item.oracle
            cell_params = dict(item.cell_params)
        else:
            name = item
            variant = variants.get(name)
            base = variant.estimator if variant else name
            kw = dict(variant.params) if variant else dict(params.get(name, {}))
            oracle = bool(variant and variant.oracle)
            cell_params = dict(variant.cell_params) if variant else {}
            if cell_values is not None:
                kw.update({p: float(cell_values[q]) for p, q in cell_params.items()})
            try:
                cls = get_class(base)
            except Exception as exc:  # unknown, or an optional dependency is not installed
                if explicit:
                    raise ConfigError(f"estimators: {name!r} cannot be loaded: "
                                      f"{type(exc).__name__}: {exc}") from None
                skipped[name] = f"cannot be loaded ({type(exc).__name__}: {exc})"
                continue
        files = cls.file_parameters() if hasattr(cls, "file_parameters") else {}
        for key, decl in files.items():
            if decl.kind in STUDY_DEFAULTS and key not in kw and decl.kind in defaults:
                kw[key] = defaults[decl.kind]
        entry = (item if isinstance(item, EstimatorEntry) and kw == item.params
                 else EstimatorEntry(name=name, cls=cls, params=kw, oracle=oracle,
                                     cell_params=cell_params))
        try:
            # A setting out of its declared range is the study file's error: refused here,
            # before any simulation, not reported in every cell after it.
            entry.instance.validate_params()
        except InvalidParameterError as exc:
            raise ConfigError(f"estimator_params.{name}: {exc}") from None
        except Exception:  # e.g. a checkpoint that cannot be read: the run reports it below
            pass
        try:
            # From an instance: an estimator may derive its channels from its parameters
            # (e.g. a checkpoint's inputs).
            required = tuple(entry.instance.required_channels)
        except Exception as exc:
            if explicit:  # asked for by name: its failure is reported in each of its cells
                entries.append(_resolved(entry))
                continue
            skipped[name] = f"cannot be built ({type(exc).__name__}: {exc})"
            continue
        missing = [c for c in required if c not in have]
        if missing:
            if explicit:
                raise ConfigError(f"estimators: {name!r} {_missing_note(missing)}")
            skipped[name] = _missing_note(missing)
            continue
        entries.append(_resolved(entry))
    return entries, skipped


def _resolved(entry: EstimatorEntry) -> EstimatorEntry:
    """``entry`` with what every later stage reads of it read now, once."""
    for name in ("identity", "resolved_params", "parameter_count"):
        getattr(entry, name)
    return entry


# --- the unit of work ---------------------------------------------------------------------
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
        ``us_per_step`` (wall time of ``run`` per sample [µs]), ``error`` (None or the
        message), ``provenance`` (see :func:`estimator_provenance`), ``events`` (the
        estimator's ``events_`` as ``[t, message]`` pairs, or None).
    """
    return _estimate(entry, stream, None)[0]


def estimate_streams(entry: EstimatorEntry, streams: Sequence[pd.DataFrame]
                     ) -> list[dict[str, Any]]:
    """:func:`estimate_task` over many streams in one call: one unit of work per chunk.

    One instance serves the streams one after the other (``run`` resets it, as the interface
    requires), so the untimed warm-up run (one-time set-up of a compiled model, first pandas
    calls) is done once instead of once per stream; after a failure the next stream gets a
    new instance, warmed up again. Each estimate is the one :func:`estimate_task` gives.

    Parameters
    ----------
    entry : EstimatorEntry
        The estimator.
    streams : sequence of DataFrame
        Column ``t`` and the sensor channels of each stream (no truth).

    Returns
    -------
    list of dict
        One :func:`estimate_task` result per stream, in order.
    """
    out, warm = [], None
    for stream in streams:
        res, warm = _estimate(entry, stream, warm)
        out.append(res)
    return out


def _estimate(entry: EstimatorEntry, stream: pd.DataFrame,
              warm: tuple[Any, dict[str, Any]] | None
              ) -> tuple[dict[str, Any], tuple[Any, dict[str, Any]] | None]:
    """One stream's result, and (instance, its provenance) for the next stream (None after a
    failure: the next stream builds a new one)."""
    result: dict[str, Any] = {"frame": None, "us_per_step": math.nan, "error": None,
                              "provenance": {}, "events": None}
    try:
        if warm is None:
            est = entry.build()
            # Read from the new instance, before anything ran on it.
            result["provenance"] = estimator_provenance(est)
            # One-time set-up (building and loading a compiled model, first pandas calls) is
            # not per-step cost: run a short head of the stream once before the timed run.
            # run() resets, so the warm-up leaves no trace in the estimate.
            est.run(stream.iloc[:WARM_SAMPLES])
            warm = (est, result["provenance"])
        else:
            est, result["provenance"] = warm[0], dict(warm[1])
        # run() returns the diagnostics the estimator declares (the NIS columns with
        # tags.gives_nis): one call, timed over the whole stream.
        start = time.perf_counter()
        frame = est.run(stream)
        elapsed = time.perf_counter() - start
        result["us_per_step"] = elapsed / max(len(stream), 1) * 1e6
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
        # What the estimator recorded on the way (rejections, restarts, spins): JSON-able.
        result["events"] = [[float(tk), str(msg)] for tk, msg in getattr(est, "events_", [])]
    except Exception as exc:  # reported in the estimator's cells; the study goes on
        result["error"] = f"{type(exc).__name__}: {exc}"
        result["frame"] = None
        return result, None
    return result, warm
