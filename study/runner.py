"""The study runner: simulate (cached), run every estimator on the same streams, score.

Two entry points:

* :func:`run_study` takes a :class:`study.config.Study`: it simulates the study's cells (or
  loads them from the cache), then calls :func:`run_on_dataset`.
* :func:`run_on_dataset` takes any :class:`vehicle.simulate.Dataset` in the data-contract
  layout (simulated, or imported from vehicle logs): each run is one cell.

Every estimator gets the same streams (``t`` and the sensor channels; the truth stays here).
Work runs in parallel over cells x estimators (:mod:`study.execute`: local processes by default,
or a Dask cluster). Each finished estimate is saved to the cache at once and atomically, so an
interrupted run resumes with only the missing work. An estimator that raises or returns a
non-finite vy is reported in its cells with the error; the rest of the study completes.
The data outputs (``metrics.csv``, ``metrics.parquet``, ``estimates.parquet``) are written
by :func:`write_outputs`; the report by :func:`study.report.write_report`.

The parts by role: :mod:`study.result` (result and progress types), :mod:`study.simulation`
(the dataset, cached, local or Dask), :mod:`study.tasks` (selection and the unit of work),
:mod:`study.identity` (cache identity), :mod:`study.scoring` (the one scorer),
:mod:`study.training_check` (learned estimators' training data), :mod:`study.outputs`
(provenance and writing); this module schedules them.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from estimators.registry import check_keywords, get_class
from study import cache as cache_mod
from study import execute
from study.config import ScoringPolicy, Study, WarmupPolicy, cell_name, cell_truth
from study.execute import check_scheduler
from study.outdir import check_cache_dir, check_out_dir
from study.outputs import run_provenance, write_outputs
from study.result import (  # noqa: F401  (re-exported: the runner's public types)
    FAILED_METRICS,
    METRICS_COLUMNS,
    NullProgress,
    ProgressHook,
    StudyResult,
)
from study.scoring import score_all, truth_table
from study.simulation import (  # noqa: F401  (re-exported)
    default_cache_dir,
    simulate_cached,
    simulate_distributed,
)
from study.tasks import (
    EstimatorEntry,
    EstimatorVariant,
    check_workers,
    estimate_task,
    select_estimators,
)
from study.training_check import (  # noqa: F401  (re-exported)
    check_training_data,
    training_grid_reference,
)
from vehicle.channels import SENSOR_NAMES
from vehicle.dataset import Dataset, dataset_hash


def study_estimators(study: Study, names: Sequence[str] | None, *,
                     vehicle: str | None = None, cell_values: Mapping[str, float] | None = None,
                     ) -> tuple[list[EstimatorEntry], dict[str, str]]:
    """The estimators ``study`` runs, resolved as ``study run`` resolves them.

    The one resolution of a study's estimators (:func:`study.tasks.select_estimators` with the
    study's ``[estimator_params]``, variants and defaults: its estimator vehicle file and sensor
    spec), used by :func:`run_study` and by ``study export --format c``.

    Parameters
    ----------
    study : Study
        The study.
    names : sequence of str or None
        Registered names or variant labels (None: the study's selection).
    vehicle : str, optional
        The estimators' vehicle file instead of the study's ``estimator_vehicle`` (a cell's
        own car).
    cell_values : mapping, optional
        One cell's truth quantities (:func:`study.config.cell_truth`) for the oracle
        variants given them; None: those variants' entries are placeholders.

    Returns
    -------
    entries, skipped
        As :func:`study.tasks.select_estimators`.
    """
    return select_estimators(
        names, study.estimator_params, channels=SENSOR_NAMES, variants=study.estimator_variants,
        study_defaults={"vehicle": vehicle or study.estimator_vehicle,
                        "sensor_spec": study.sensors}, cell_values=cell_values)


def _cell_entries(study: Study, names: Sequence[str] | None,
                  entries: Sequence[EstimatorEntry]
                  ) -> tuple[dict[str, list[EstimatorEntry]], dict[str, str],
                             dict[str, dict[str, dict[str, float]]]]:
    """The entries of each cell whose estimators differ from the study's ``entries``.

    Two things make a cell's entries its own: a car of its own (the same estimators, each
    with that car's vehicle file) and the oracle variants given a truth quantity of the cell
    (``cell_params``: each cell's entry has that cell's value, so its own cache identity).
    Entries are resolved once per distinct (vehicle, cell values).

    Returns
    -------
    cell_entries : dict
        Cell name -> its entries (in the order of ``entries``), for the cells that differ.
    own : dict
        Cell name -> its estimators' vehicle, where it is not the study's.
    told : dict
        Variant label -> cell name -> parameter -> the value it was given.
    """
    own = {} if study.uniform else {
        c.name: v for c in study.cells
        if (v := study.cell_estimator_vehicle(c)) != study.estimator_vehicle}
    of_vehicle = {v: study_estimators(study, names, vehicle=v)[0]
                  for v in dict.fromkeys(own.values())}
    truthful = [e.name for e in entries if e.cell_params]
    cell_entries: dict[str, list[EstimatorEntry]] = {c: of_vehicle[v] for c, v in own.items()}
    told: dict[str, dict[str, dict[str, float]]] = {n: {} for n in truthful}
    if not truthful:
        return cell_entries, own, told
    resolved: dict[tuple[str, tuple], dict[str, EstimatorEntry]] = {}
    for c in study.cells:
        vehicle = own.get(c.name, study.estimator_vehicle)
        values = cell_truth(c)
        key = (vehicle, tuple(sorted(values.items())))
        if key not in resolved:
            resolved[key] = {e.name: e for e in study_estimators(
                study, truthful, vehicle=vehicle, cell_values=values)[0]}
        group = [resolved[key].get(e.name, e) for e in cell_entries.get(c.name, entries)]
        cell_entries[c.name] = group
        for e in group:
            if e.cell_params:
                told[e.name][c.name] = {p: e.params[p] for p in e.cell_params}
    return cell_entries, own, told


def run_study(
    study: Study,
    out_dir: str | Path,
    *,
    estimators: Sequence[str] | None = None,
    cache_dir: str | Path | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: ProgressHook | None = None,
) -> StudyResult:
    """Run a study: simulate (cached), estimate (cached per estimator and cell), score.

    Parameters
    ----------
    study : Study
        The study (see :func:`study.config.load_study`).
    out_dir : path
        Output folder (data outputs and report; the cache by default under ``.cache``).
    estimators : sequence of str or EstimatorEntry, optional
        Overrides the study's list (registered names, the study's variant labels, or ready
        entries); None and no list in the study: every registered estimator that can run on
        the streams.
    cache_dir : path, optional
        Cache folder (default ``<out_dir>/.cache``).
    workers : int, optional
        Local worker processes (default: CPU cores); 1 runs in this process.
    scheduler : str, optional
        Dask scheduler address; simulation and estimation then run on that cluster.
    progress : ProgressHook, optional
        Progress reporting (stages ``simulate``, ``estimate``).

    Returns
    -------
    StudyResult
        Also written to ``out_dir`` by :func:`write_outputs`.
    """
    t0 = time.perf_counter()
    names = list(estimators) if estimators is not None else (
        list(study.estimators) if study.estimators is not None else None)
    # Everything that can be checked is checked before minutes of simulation: the estimators
    # are resolved here, once (a simulated stream carries every sensor channel).
    check_workers(workers)
    check_out_dir(out_dir, "study")
    if cache_dir is not None:
        check_cache_dir(cache_dir)
    if scheduler is not None:
        check_scheduler(scheduler)
    entries, skipped = study_estimators(study, names)
    cell_entries, own, told = _cell_entries(study, names, entries)
    cache = cache_mod.StudyCache(cache_dir or default_cache_dir(out_dir))
    ds, key, simulated = simulate_cached(study, cache, workers=workers, scheduler=scheduler,
                                         progress=progress)
    t_sim = time.perf_counter() - t0
    cells = [c.name for c in study.cells]
    result = run_on_dataset(
        ds, entries, out_dir, cell_names=cells, warmup=study.warmup, scoring=study.scoring,
        cache_dir=cache.root, workers=workers, scheduler=scheduler, progress=progress,
        study_name=study.name, skipped=skipped, cell_entries=cell_entries,
        provenance={"study": study.source, "study_sha256": study.source_sha256,
                    "study_description": study.description, "seeds": study.seeds,
                    "dataset_key": key, "vehicle": study.vehicle, "sensors": study.sensors},
    )
    if own:
        result.provenance["cell_estimator_vehicles"] = dict(own)
    if told:
        result.provenance["cell_params"] = told
    training = check_training_data(study, cache, result.provenance.get("estimators", {}),
                                   workers=workers)
    if training:
        result.provenance["training_data"] = training
    result.stats.update(simulated=simulated, simulate_s=t_sim,
                        wall_s=time.perf_counter() - t0,
                        cache_invalid=[*cache.invalid, *result.stats.get("cache_invalid", [])])
    return result


def _check_run_ids(dataset: Dataset) -> None:
    """Every run has samples and every sample belongs to a listed run (named in the error)."""
    for col, table in (("run_id", dataset.runs), ("run_id", dataset.samples)):
        if col not in table.columns:
            which = "runs" if table is dataset.runs else "samples"
            raise ValueError(f"dataset.{which}: missing column {col!r}")
    listed = set(dataset.runs["run_id"].tolist())
    sampled = set(dataset.samples["run_id"].unique().tolist())
    stray = sorted(sampled - listed)
    if stray:
        raise ValueError(f"dataset.samples: run_id {stray[0]!r} is not in dataset.runs (runs "
                         f"listed: {sorted(listed)[:5]}{'...' if len(listed) > 5 else ''}); "
                         "every sample's run_id must have a row in runs")
    empty = sorted(listed - sampled)
    if empty:
        raise ValueError(f"dataset.runs: run_id {empty[0]!r} has no samples in "
                         "dataset.samples")


def _cells_table(runs: pd.DataFrame, cell_names: Sequence[str] | None) -> pd.DataFrame:
    cells = runs.copy()
    if cell_names is not None:
        if len(cell_names) != len(runs):
            raise ValueError(f"cell_names: expected {len(runs)} names (one per run), got "
                             f"{len(cell_names)}")
        names = list(cell_names)
    elif "cell" in runs.columns:
        names = runs["cell"].astype(str).tolist()
    else:
        names = [cell_name(float(v), float(m)) for v, m in zip(runs["speed_kmh"], runs["mu"],
                                                                 strict=True)]
    seen: dict[str, int] = {}
    for n in names:
        seen[n] = seen.get(n, 0) + 1
    # Repeated (speed, mu) pairs in imported logs: keep them apart by run id.
    names = [f"{n}_r{int(r)}" if seen[n] > 1 else n
             for n, r in zip(names, runs["run_id"], strict=True)]
    cells["cell"] = names
    front = ["cell", "run_id", "speed_kmh", "mu"]
    return cells[front + [c for c in cells.columns if c not in front]].reset_index(drop=True)


def run_on_dataset(
    dataset,
    estimators: Sequence[str | EstimatorEntry] | None,
    out_dir: str | Path,
    *,
    cell_names: Sequence[str] | None = None,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    warmup: WarmupPolicy | None = None,
    scoring: ScoringPolicy | None = None,
    cache_dir: str | Path | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: ProgressHook | None = None,
    variants: Mapping[str, EstimatorVariant] | None = None,
    study_name: str = "dataset",
    study_defaults: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any] | None = None,
    skipped: Mapping[str, str] | None = None,
    cell_entries: Mapping[str, Sequence[EstimatorEntry]] | None = None,
    output_kind: str = "study",
) -> StudyResult:
    """Run estimators on an already-built dataset (simulated or imported logs) and score them.

    This is the entry point for data that does not come from a study file: each run of
    ``dataset`` is one cell; every estimator gets the same stream of each run (``t`` and the
    sensor channels the dataset has); the truth columns (``true_vy``, ``true_sideslip``, or
    ``true_vx`` to derive the sideslip) are used for scoring only.

    Parameters
    ----------
    dataset : vehicle.simulate.Dataset
        ``runs`` (``run_id``, ``speed_kmh``, ``mu``, ...) and ``samples`` (``run_id``, ``t``,
        sensor and truth channels), as :func:`vehicle.dataset.load_dataset` returns.
    estimators : sequence of str or EstimatorEntry, or None
        Registered names, variant labels, ready entries, or None for every registered
        estimator that can run on the dataset's channels (see
        :func:`study.tasks.select_estimators`).
    out_dir : path
        Output folder; the data outputs are written there (:func:`write_outputs`).
    cell_names : sequence of str, optional
        One name per run (default: the runs' ``cell`` column, else ``v<speed>_mu<mu>``).
    params : mapping, optional
        Estimator name -> constructor keyword arguments (for names given as str).
    warmup : WarmupPolicy, optional
        Initial time left out of every metric (default: none).
    scoring : ScoringPolicy, optional
        Speed gate of the metrics (default: 5 km/h).
    cache_dir : path, optional
        Cache folder (default ``<out_dir>/.cache``).
    workers, scheduler, progress
        See :func:`run_study`.
    variants : mapping, optional
        Label -> :class:`study.tasks.EstimatorVariant`, selectable by label.
    study_name : str
        Name for the report.
    study_defaults : mapping, optional
        ``vehicle`` / ``sensor_spec`` given to estimators that take them and are not told
        otherwise (default: the dataset's ``attrs``).
    provenance : mapping, optional
        Extra provenance entries for the report.
    skipped : mapping, optional
        Estimator name -> why it was left out, where ``estimators`` were resolved before
        (:func:`run_study` resolves them before simulating).
    cell_entries : mapping, optional
        Cell name -> the resolved entries of that cell's estimators, where they differ from
        ``estimators`` (a study whose cells have cars of their own: the same names, each
        with its own car's vehicle file); the report's estimator list is ``estimators``'.
    output_kind : {"study", "logs"}
        The kind of output folder (:func:`study.outdir.check_out_dir`): a study's outputs and
        a log run's are never written into each other's folders.

    Returns
    -------
    StudyResult

    Raises
    ------
    TypeError
        ``dataset`` is not a :class:`vehicle.dataset.Dataset` (a DataFrame, say).
    ValueError
        Samples of a run that ``dataset.runs`` does not list, or a run without samples.
    estimators.validation.UnknownParameterError
        ``params`` names a parameter the estimator does not take.
    """
    t0 = time.perf_counter()
    if not isinstance(dataset, Dataset):
        raise TypeError(f"dataset: expected a vehicle.dataset.Dataset (runs and samples "
                        f"tables, e.g. from vehicle.dataset.load_dataset), got "
                        f"{type(dataset).__name__}")
    check_workers(workers)
    check_out_dir(out_dir, output_kind)
    if cache_dir is not None:
        check_cache_dir(cache_dir)
    _check_run_ids(dataset)
    if scheduler is not None:
        check_scheduler(scheduler)
    for name, kw in (params or {}).items():
        if name not in (variants or {}):  # as make() does: an unknown keyword is named
            check_keywords(get_class(name), kw, name)
    warmup = warmup or WarmupPolicy()
    scoring = scoring or ScoringPolicy()
    progress = progress or NullProgress()
    cache = cache_mod.StudyCache(cache_dir or default_cache_dir(out_dir))
    cells = _cells_table(dataset.runs, cell_names)
    channels = [c for c in SENSOR_NAMES if c in dataset.samples.columns]
    defaults = dict(study_defaults or {})
    defaults.setdefault("vehicle", dataset.attrs.get("vehicle"))
    defaults.setdefault("sensor_spec", dataset.attrs.get("sensors"))
    defaults = {k: v for k, v in defaults.items() if v is not None}
    entries, left_out = select_estimators(estimators, params, channels=channels,
                                          study_defaults=defaults, variants=variants)
    skipped = {**(skipped or {}), **left_out}
    names = [e.name for e in entries]
    for cell, group in (cell_entries or {}).items():
        if [e.name for e in group] != names:
            raise ValueError(f"cell_entries: the estimators of cell {cell!r} "
                             f"{[e.name for e in group]} differ from the study's {names}")

    for e in entries:
        missing = [c for c in cells["cell"] if c not in (cell_entries or {})]
        if e.placeholder and missing:
            raise ValueError(f"estimators: {e.name!r} is given each cell's "
                             f"{', '.join(sorted(set(e.cell_params.values())))} (an oracle "
                             f"variant) but cell {missing[0]!r} has no entry of its own; "
                             "such a variant runs in a study (run_study), whose cells have "
                             "that truth")
        for c, group in (cell_entries or {}).items():
            mine = next(g for g in group if g.name == e.name)
            if e.cell_params and mine.placeholder:
                raise ValueError(f"cell_entries: {e.name!r} of cell {c!r} has no value for "
                                 f"{', '.join(e.cell_params)}")

    def entries_for(cell: str) -> Sequence[EstimatorEntry]:
        return (cell_entries or {}).get(cell, entries)
    ds_hash = dataset.attrs.get("hash") or dataset_hash(dataset)

    groups = dict(tuple(dataset.samples.groupby("run_id", sort=False)))
    streams, truths = {}, {}
    for cell, run_id in zip(cells["cell"], cells["run_id"], strict=True):
        s = groups[run_id].reset_index(drop=True)
        streams[cell] = s[["t", *channels]]
        truths[cell] = truth_table(s)

    # Keys and cache look-up; the rest becomes tasks.
    keys: dict[tuple[str, str], str] = {}
    entry_at: dict[tuple[str, str], EstimatorEntry] = {}
    for cell, run_id in zip(cells["cell"], cells["run_id"], strict=True):
        for e in entries_for(cell):
            entry_at[(e.name, cell)] = e
            keys[(e.name, cell)] = cache_mod.digest(
                {"estimator": e.identity, "dataset": ds_hash, "run_id": int(run_id)})
    done: dict[tuple[str, str], dict[str, Any]] = {}
    todo: list[tuple[str, str]] = []
    for pair, key in keys.items():
        entry = cache.load_estimate(key)  # None: absent, or damaged (discarded, reported)
        if entry is not None:
            frame, meta = entry
            done[pair] = {"frame": frame, "us_per_step": meta.get("us_per_step", np.nan),
                          "error": None, "provenance": meta.get("provenance", {}),
                          "events": meta.get("events")}
        else:
            todo.append(pair)
    n_cached = len(done)
    # Longest streams first, filters with a covariance (the costliest) first among equals:
    # the slowest tasks start early and the workers finish together.
    todo.sort(key=lambda p: (-len(streams[p[1]]),
                             not getattr(entry_at[p].cls, "tags", None)
                             or not entry_at[p].cls.tags.gives_covariance))
    progress.start("estimate", len(keys))
    progress.advance("estimate", n_cached)

    def on_done(i: int, res: dict[str, Any]) -> None:
        pair = todo[i]
        if res["error"] is None:  # failures are not cached: they are redone next time
            cache.save_estimate(keys[pair], res["frame"],
                                {"estimator": pair[0], "cell": pair[1],
                                 "us_per_step": res["us_per_step"],
                                 "provenance": res["provenance"],
                                 # The estimator's events_ (where the task returns them):
                                 # the spin flags the report counts.
                                 **({"events": [list(e) for e in res["events"]]}
                                    if res.get("events") is not None else {})})
        done[pair] = res
        progress.advance("estimate", 1)

    t_est = time.perf_counter()
    execute.run_tasks(estimate_task, [(entry_at[p], streams[p[1]]) for p in todo], on_done,
              workers=workers, scheduler=scheduler)
    t_est = time.perf_counter() - t_est

    metrics, estimates, failures = score_all(entries, cells, done, truths, warmup,
                                             scoring)
    prov = run_provenance(entries, done, ds_hash, dataset, provenance, workers, scheduler)
    result = StudyResult(name=study_name, cells=cells, estimators=entries, skipped=skipped,
                         metrics=metrics, estimates=estimates,
                         truth=pd.concat([t.assign(cell=c) for c, t in truths.items()],
                                         ignore_index=True),
                         failures=failures, warmup=warmup, scoring=scoring,
                         provenance=prov,
                         stats={"simulated": False, "estimated": len(todo), "cached": n_cached,
                                "estimate_s": t_est, "wall_s": time.perf_counter() - t0,
                                "cache_invalid": list(cache.invalid)})
    write_outputs(result, out_dir, output_kind)
    return result
