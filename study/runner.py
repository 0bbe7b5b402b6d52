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
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from study import cache as cache_mod
from study.config import ScoringPolicy, Study, WarmupPolicy, cell_name
from study.identity import estimator_identity
from study.metrics import METRIC_INFO, METRICS, score
from study.outdir import MANIFEST, check_out_dir
from study.tasks import (
    EstimatorEntry,
    EstimatorVariant,
    check_estimator_names,
    check_workers,
    estimate_task,
    select_estimators,
)
from vehicle.channels import SENSOR_NAMES

#: Metric rows of a failed (estimator, cell): every accuracy metric, NaN.
FAILED_METRICS = ("rmse_vy", "mae_vy", "max_abs_error_vy", "rmse_sideslip_deg", "nrmse_vy",
                  "us_per_step")
METRICS_COLUMNS = ["estimator", "cell", "speed_kmh", "mu", "metric", "unit", "value", "error"]


class ProgressHook(Protocol):
    """What the runner reports progress to (the CLI's rich bars implement it)."""

    def start(self, stage: str, total: int) -> None: ...

    def advance(self, stage: str, n: int = 1) -> None: ...


class NullProgress:
    """A progress hook that shows nothing."""

    def start(self, stage: str, total: int) -> None:
        pass

    def advance(self, stage: str, n: int = 1) -> None:
        pass


@dataclass
class StudyResult:
    """Everything a report needs.

    Attributes
    ----------
    name : str
        Study name.
    cells : DataFrame
        One row per cell: ``cell``, ``run_id``, ``speed_kmh``, ``mu`` and the other run fields.
    estimators : list of EstimatorEntry
        The estimators run, in report order.
    skipped : dict
        Estimators not selected by default, and why.
    metrics : DataFrame
        The tidy table (:data:`METRICS_COLUMNS`): one row per estimator, cell and metric.
    estimates : DataFrame
        ``estimator``, ``cell``, ``t`` and the estimate columns of every successful task.
    truth : DataFrame
        ``cell``, ``t``, ``true_vy``, ``true_sideslip`` (for figures).
    failures : DataFrame
        ``estimator``, ``cell``, ``error`` of every failed task.
    warmup : WarmupPolicy
        The warm-up policy the metrics used.
    scoring : ScoringPolicy
        The speed gate the metrics used.
    provenance : dict
        See :func:`run_on_dataset`.
    stats : dict
        ``simulated`` (bool), ``estimated`` (tasks run now), ``cached`` (tasks from cache),
        ``wall_s`` and per-stage times [s].
    """

    name: str
    cells: pd.DataFrame
    estimators: list[EstimatorEntry]
    skipped: dict[str, str]
    metrics: pd.DataFrame
    estimates: pd.DataFrame
    truth: pd.DataFrame
    failures: pd.DataFrame
    warmup: WarmupPolicy
    provenance: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    scoring: ScoringPolicy = ScoringPolicy()

    def table(self, metric: str) -> pd.DataFrame:
        """One metric as a wide table: index (estimator, cell), the value."""
        m = self.metrics[self.metrics["metric"] == metric]
        return m.set_index(["estimator", "cell"])["value"]


def default_cache_dir(out_dir: str | Path) -> Path:
    """The cache folder of an output folder: ``<out>/.cache``."""
    return Path(out_dir) / ".cache"


# --- simulation --------------------------------------------------------------------------
def _simulate_part(scenarios: list, vehicle, sensors) -> Any:
    from vehicle.simulate import simulate

    return simulate(scenarios, vehicle=vehicle, sensors=sensors, workers=1)


def simulate_distributed(scenarios: Sequence[Any], vehicle, sensors, scheduler: str, *,
                         parts: int | None = None, progress=None):
    """Simulate on a Dask cluster: the scenarios in ``parts`` parts, merged in order.

    The simulator's result does not depend on how runs are batched (each run is integrated
    independently and its sensor noise depends only on its seed), so the merged dataset is
    the one :func:`vehicle.simulate.simulate` gives for all scenarios at once.

    Parameters
    ----------
    scenarios : sequence of Scenario
        The runs; ``run_id`` is the position in this sequence.
    vehicle : VehicleParams
    sensors : SensorSpec
    scheduler : str
        Dask scheduler address.
    parts : int, optional
        Number of parts (default: one per worker thread of the cluster, at most one a run).
    progress : callable, optional
        Called with the number of runs just finished.
    """
    from study.execute import run_tasks
    from vehicle.simulate import Dataset

    scenarios = list(scenarios)
    if parts is None:
        from distributed import Client

        with Client(scheduler, set_as_default=False) as client:
            parts = max(1, sum(client.nthreads().values()))
    parts = max(1, min(parts, len(scenarios)))
    # Interleaved parts: long and short records spread over the workers.
    index = [list(range(i, len(scenarios), parts)) for i in range(parts)]
    results: dict[int, Any] = {}

    def on_done(i: int, ds) -> None:
        results[i] = ds
        if progress is not None:
            progress(len(index[i]))

    run_tasks(_simulate_part, [([scenarios[j] for j in idx], vehicle, sensors)
                               for idx in index], on_done, scheduler=scheduler)
    runs, samples = [], []
    for i, idx in enumerate(index):
        ds = results[i]
        ids = np.asarray(idx, dtype=np.int64)
        r = ds.runs.copy()
        r["run_id"] = ids[r["run_id"].to_numpy()]
        s_ = ds.samples.copy()
        s_["run_id"] = ids[s_["run_id"].to_numpy()]
        runs.append(r)
        samples.append(s_)
    run_tab = pd.concat(runs).sort_values("run_id", kind="stable").reset_index(drop=True)
    sample_tab = (pd.concat(samples).sort_values("run_id", kind="stable")
                  .reset_index(drop=True))
    return Dataset(runs=run_tab, samples=sample_tab, attrs=dict(results[0].attrs))


def simulate_cached(study: Study, cache: cache_mod.StudyCache, *, workers: int | None = None,
                    scheduler: str | None = None, progress: ProgressHook | None = None):
    """The study's dataset: from the cache if present, else simulated and saved.

    Simulation runs on local processes, or on the Dask cluster at ``scheduler``
    (:func:`simulate_distributed`).

    Returns
    -------
    dataset : vehicle.simulate.Dataset
    key : str
        The dataset's cache key.
    simulated : bool
        Whether it was simulated now.
    """
    from vehicle.params import load_vehicle
    from vehicle.sensors import load_sensor_spec
    from vehicle.simulate import DEFAULT_DT_S, simulate

    progress = progress or NullProgress()
    vp = load_vehicle(study.vehicle)
    spec = load_sensor_spec(study.sensors)
    key = cache_mod.dataset_key(study.scenarios, vp, spec, DEFAULT_DT_S)
    progress.start("simulate", len(study.cells))
    cached = cache.load_dataset(key)  # None: absent, or damaged (discarded and reported)
    if cached is not None:
        progress.advance("simulate", len(study.cells))
        return cached, key, False
    if scheduler is None:
        ds = simulate(study.scenarios, vehicle=vp, sensors=spec, workers=workers,
                      progress=lambda k: progress.advance("simulate", k))
    else:
        ds = simulate_distributed(study.scenarios, vp, spec, scheduler,
                                  progress=lambda k: progress.advance("simulate", k))
    ds.attrs.update(vehicle_source=study.vehicle, sensors_source=study.sensors)
    cache.save_dataset(key, ds)
    return ds, key, True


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
    # Everything that can be checked is checked before minutes of simulation.
    check_workers(workers)
    check_out_dir(out_dir, "run")
    if names is not None:
        check_estimator_names([n.name if isinstance(n, EstimatorEntry) else n for n in names],
                              extra=[*study.estimator_variants,
                                     *(n.name for n in names if isinstance(n, EstimatorEntry))])
    cache = cache_mod.StudyCache(cache_dir or default_cache_dir(out_dir))
    ds, key, simulated = simulate_cached(study, cache, workers=workers, scheduler=scheduler,
                                         progress=progress)
    t_sim = time.perf_counter() - t0
    cells = [c.name for c in study.cells]
    result = run_on_dataset(
        ds, names, out_dir, cell_names=cells, params=study.estimator_params,
        warmup=study.warmup, scoring=study.scoring, cache_dir=cache.root, workers=workers,
        scheduler=scheduler,
        progress=progress, study_name=study.name, variants=study.estimator_variants,
        study_defaults={"vehicle": study.estimator_vehicle, "sensor_spec": study.sensors},
        provenance={"study": study.source, "study_sha256": study.source_sha256,
                    "study_description": study.description, "seeds": study.seeds,
                    "dataset_key": key, "vehicle": study.vehicle, "sensors": study.sensors},
    )
    training = check_training_data(study, cache, result.provenance.get("estimators", {}),
                                   workers=workers)
    if training:
        result.provenance["training_data"] = training
    result.stats.update(simulated=simulated, simulate_s=t_sim,
                        wall_s=time.perf_counter() - t0,
                        cache_invalid=[*cache.invalid, *result.stats.get("cache_invalid", [])])
    return result


def _training_fingerprint(prov: Mapping[str, Any]) -> dict[str, Any] | None:
    """A learned estimator's training-data fingerprint: from its ``info()``, else from the
    JSON of the checkpoint it names."""
    from study.fingerprint import CHECKPOINT_KEY

    fp = prov.get(CHECKPOINT_KEY)
    if isinstance(fp, Mapping):
        return dict(fp)
    ref = prov.get("checkpoint")
    if not ref:
        return None
    try:
        from estimators.lstm.checkpoint import read_metadata

        fp = read_metadata(ref).get(CHECKPOINT_KEY)
    except Exception:  # another kind of checkpoint, or torch-free install: no fingerprint
        return None
    return dict(fp) if isinstance(fp, Mapping) else None


def training_grid_reference(study: Study, cache: cache_mod.StudyCache, grid_name: str = "train",
                            *, workers: int | None = None) -> dict[str, Any]:
    """Hash and fingerprint of the training grid simulated now with the study's vehicle and
    sensors (cached by the grid's dataset key: only these, not the data).

    Returns
    -------
    dict
        ``grid``, ``hash`` (bit-exact, this machine), ``fingerprint``
        (:func:`study.fingerprint.data_fingerprint`).
    """
    import json

    from study.fingerprint import data_fingerprint
    from vehicle.dataset import dataset_hash
    from vehicle.grids import grid
    from vehicle.params import load_vehicle
    from vehicle.sensors import load_sensor_spec
    from vehicle.simulate import DEFAULT_DT_S, simulate

    vp, spec = load_vehicle(study.vehicle), load_sensor_spec(study.sensors)
    scenarios = grid(grid_name)
    key = cache_mod.dataset_key(scenarios, vp, spec, DEFAULT_DT_S)
    path = cache.root / "training-hashes" / f"{key}.json"
    try:
        ref = json.loads(path.read_text())
        if {"hash", "fingerprint"} <= set(ref):
            return ref
    except (OSError, ValueError):  # absent or damaged: recomputed
        pass
    ds = simulate(scenarios, vehicle=vp, sensors=spec, workers=workers)
    ref = {"grid": grid_name, "hash": dataset_hash(ds),
           "fingerprint": data_fingerprint(ds.samples, n_runs=len(ds.runs), generator={
               "grid": grid_name, "vehicle": study.vehicle, "sensors": study.sensors})}
    cache_mod.write_text_atomic(json.dumps(ref), path)
    return ref


def check_training_data(study: Study, cache: cache_mod.StudyCache,
                        estimator_info: Mapping[str, Any], *, grid_name: str = "train",
                        workers: int | None = None) -> dict[str, Any]:
    """Compare each learned estimator's training data with what this study would train on.

    A learned estimator reports its training data: a fingerprint (column statistics, in its
    checkpoint's JSON or its ``info()``) and the bit-exact ``training_dataset_hash``. The
    reference training grid (``grid_name``) is simulated with this study's vehicle, sensors
    and the current simulator; the fingerprints are compared with a tolerance
    (:func:`study.fingerprint.compare_fingerprints`), so the verdict holds across machines
    whose floating-point results differ in the last digits. Without a fingerprint the hashes
    are compared (exact: on another machine they may differ with the same data).

    Returns
    -------
    dict
        Empty when no estimator reports its training data; else ``grid``, ``grid_hash`` and,
        per estimator, ``{"trained_on": hash, "matches": bool, "by": "fingerprint" or
        "hash", "detail": the largest difference, if any}``.
    """
    from study.fingerprint import compare_fingerprints

    learned = {}
    for name, info in estimator_info.items():
        prov = info.get("provenance") if isinstance(info, Mapping) else None
        if not isinstance(prov, Mapping):
            continue
        fp = _training_fingerprint(prov)
        if fp is not None or prov.get("training_dataset_hash"):
            learned[name] = (str(prov.get("training_dataset_hash") or ""), fp)
    if not learned:
        return {}
    ref = training_grid_reference(study, cache, grid_name, workers=workers)
    out: dict[str, Any] = {"grid": grid_name, "grid_hash": ref["hash"], "estimators": {}}
    for name, (h, fp) in learned.items():
        if fp is not None:
            ok, detail = compare_fingerprints(fp, ref["fingerprint"])
            out["estimators"][name] = {"trained_on": h, "matches": ok, "by": "fingerprint",
                                       "detail": detail}
        else:
            out["estimators"][name] = {"trained_on": h, "matches": h == ref["hash"],
                                       "by": "hash", "detail": ""}
    return out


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

    Returns
    -------
    StudyResult
    """
    from vehicle.dataset import dataset_hash

    t0 = time.perf_counter()
    check_workers(workers)
    check_out_dir(out_dir, "run")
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
    entries, skipped = select_estimators(estimators, params, channels=channels,
                                         study_defaults=defaults, variants=variants)
    ds_hash = dataset.attrs.get("hash") or dataset_hash(dataset)

    groups = dict(tuple(dataset.samples.groupby("run_id", sort=False)))
    streams, truths = {}, {}
    for cell, run_id in zip(cells["cell"], cells["run_id"], strict=True):
        s = groups[run_id].reset_index(drop=True)
        streams[cell] = s[["t", *channels]]
        truths[cell] = _truth(s)

    # Keys and cache look-up; the rest becomes tasks.
    built = {e.name: e.build() for e in entries}  # __init__ only stores: cheap
    keys: dict[tuple[str, str], str] = {}
    for e in entries:
        ident = estimator_identity(e, built[e.name])
        for cell, run_id in zip(cells["cell"], cells["run_id"], strict=True):
            keys[(e.name, cell)] = cache_mod.digest(
                {"estimator": ident, "dataset": ds_hash, "run_id": int(run_id)})
    done: dict[tuple[str, str], dict[str, Any]] = {}
    todo: list[tuple[str, str]] = []
    for pair, key in keys.items():
        entry = cache.load_estimate(key)  # None: absent, or damaged (discarded, reported)
        if entry is not None:
            frame, meta = entry
            done[pair] = {"frame": frame, "us_per_step": meta.get("us_per_step", np.nan),
                          "error": None, "provenance": meta.get("provenance", {})}
        else:
            todo.append(pair)
    n_cached = len(done)
    entry_of = {e.name: e for e in entries}
    # Longest streams first, filters with a covariance (the costliest) first among equals:
    # the slowest tasks start early and the workers finish together.
    todo.sort(key=lambda p: (-len(streams[p[1]]),
                             not getattr(entry_of[p[0]].cls, "tags", None)
                             or not entry_of[p[0]].cls.tags.gives_covariance))
    progress.start("estimate", len(keys))
    progress.advance("estimate", n_cached)

    def on_done(i: int, res: dict[str, Any]) -> None:
        pair = todo[i]
        if res["error"] is None:  # failures are not cached: they are redone next time
            cache.save_estimate(keys[pair], res["frame"],
                                {"estimator": pair[0], "cell": pair[1],
                                 "us_per_step": res["us_per_step"],
                                 "provenance": res["provenance"]})
        done[pair] = res
        progress.advance("estimate", 1)

    t_est = time.perf_counter()
    from study.execute import run_tasks

    run_tasks(estimate_task, [(entry_of[e], streams[c]) for e, c in todo], on_done,
              workers=workers, scheduler=scheduler)
    t_est = time.perf_counter() - t_est

    metrics, estimates, failures = _score_all(entries, cells, done, truths, warmup,
                                             scoring)
    prov = _provenance(entries, built, done, ds_hash, dataset, provenance, workers, scheduler)
    result = StudyResult(name=study_name, cells=cells, estimators=entries, skipped=skipped,
                         metrics=metrics, estimates=estimates,
                         truth=pd.concat([t.assign(cell=c) for c, t in truths.items()],
                                         ignore_index=True),
                         failures=failures, warmup=warmup, scoring=scoring,
                         provenance=prov,
                         stats={"simulated": False, "estimated": len(todo), "cached": n_cached,
                                "estimate_s": t_est, "wall_s": time.perf_counter() - t0,
                                "cache_invalid": list(cache.invalid)})
    write_outputs(result, out_dir)
    return result


def _truth(samples: pd.DataFrame) -> pd.DataFrame:
    if "true_vy" not in samples.columns:
        raise ValueError("dataset: samples lack true_vy; the estimators cannot be scored")
    out = samples[["t", "true_vy"]].copy()
    if "true_sideslip" in samples.columns:
        out["true_sideslip"] = samples["true_sideslip"].to_numpy()
    elif "true_vx" in samples.columns:
        out["true_sideslip"] = np.arctan2(samples["true_vy"], samples["true_vx"])
    else:
        out["true_sideslip"] = np.nan
    out["vx"] = samples["vx"].to_numpy() if "vx" in samples.columns else np.nan
    # The speed gate's reference: the true speed where known, else the ESP's.
    speed = out["vx"].to_numpy(dtype=float)
    if "true_vx" in samples.columns:
        true_vx = samples["true_vx"].to_numpy(dtype=float)
        speed = np.where(np.isfinite(true_vx), true_vx, speed)
    out["speed"] = speed
    return out


def _score_all(entries, cells, done, truths, warmup,
                                             scoring):
    rows, frames, failures = [], [], []
    for e in entries:
        for cell, speed, mu in zip(cells["cell"], cells["speed_kmh"], cells["mu"],
                                   strict=True):
            res = done[(e.name, cell)]
            base = {"estimator": e.name, "cell": cell, "speed_kmh": float(speed),
                    "mu": float(mu)}
            values: dict[str, float] = {}
            error = res["error"]
            if error is None:
                frame, truth = res["frame"], truths[cell]
                vx = frame["vx"] if "vx" in frame.columns else truth["vx"]
                try:
                    values = score(
                        truth["t"].to_numpy(), truth["true_vy"].to_numpy(),
                        truth["true_sideslip"].to_numpy(), frame["vy"].to_numpy(),
                        np.asarray(vx, float),
                        vy_var=frame["vy_var"].to_numpy() if "vy_var" in frame else None,
                        nis=frame["nis"].to_numpy() if "nis" in frame else None,
                        nis_dof=frame["nis_dof"].to_numpy() if "nis_dof" in frame else None,
                        exclude_s=warmup.exclude_s, speed_m_s=truth["speed"].to_numpy(),
                        min_speed_m_s=scoring.min_speed_m_s)
                    values["us_per_step"] = float(res["us_per_step"])
                    frames.append(frame.assign(estimator=e.name, cell=cell))
                except ValueError as exc:
                    error = f"{type(exc).__name__}: {exc}"
            if error is not None:
                failures.append({**base, "error": error})
                values = dict.fromkeys(FAILED_METRICS, np.nan)
            for m in METRICS:  # fixed metric order in the tidy table
                if m.name in values:
                    rows.append({**base, "metric": m.name, "unit": METRIC_INFO[m.name].unit,
                                 "value": float(values[m.name]), "error": error or ""})
    metrics = pd.DataFrame(rows, columns=METRICS_COLUMNS)
    estimates = (pd.concat(frames, ignore_index=True) if frames else
                 pd.DataFrame(columns=["estimator", "cell", "t", "vy"]))
    front = ["estimator", "cell", "t"]
    estimates = estimates[front + [c for c in estimates.columns if c not in front]]
    return metrics, estimates, pd.DataFrame(
        failures, columns=["estimator", "cell", "speed_kmh", "mu", "error"])


def _provenance(entries, built, done, ds_hash, dataset, extra, workers, scheduler):
    from study.execute import default_workers
    from study.provenance import git_commit, machine, now_utc, package_version
    from study.tasks import parameter_count

    est_info = {}
    for e in entries:
        est = built[e.name]
        info = {"class": f"{e.cls.__module__}.{e.cls.__qualname__}",
                "params": est.get_params() if hasattr(est, "get_params") else e.params,
                "oracle": bool(e.oracle)}
        runtime = next((r["provenance"] for (n, _), r in done.items()
                        if n == e.name and r.get("provenance")), {})
        if runtime:
            info["provenance"] = runtime
        n_par = parameter_count(est)
        if n_par is not None:
            info["parameter_count"] = n_par
        est_info[e.name] = info
    prov = {"package_version": package_version(), "git_commit": git_commit(),
            "dataset_hash": ds_hash, "dataset_attrs": dict(dataset.attrs),
            "estimators": est_info, "machine": machine(), "started": now_utc(),
            "execution": (f"Dask cluster at {scheduler}" if scheduler else
                          f"{workers or default_workers()} local process(es)")}
    prov.update(extra or {})
    return prov


def write_outputs(result: StudyResult, out_dir: str | Path) -> list[Path]:
    """Write ``metrics.csv``, ``metrics.parquet``, ``estimates.parquet`` and the manifest.

    Each file is written atomically, and only into a folder that is new, empty or one of ours
    (:func:`study.outdir.check_out_dir`); the manifest (:data:`study.outdir.MANIFEST`) marks
    the folder as a study output folder.
    """
    import json

    out = check_out_dir(out_dir, "run")
    files = [cache_mod.write_csv_atomic(result.metrics, out / "metrics.csv"),
             cache_mod.write_parquet_atomic(result.metrics, out / "metrics.parquet"),
             cache_mod.write_parquet_atomic(result.estimates, out / "estimates.parquet")]
    manifest = {"study": result.name, "estimators": [e.name for e in result.estimators],
                "cells": [str(c) for c in result.cells["cell"]],
                "started": result.provenance.get("started"),
                "files": {p.name: cache_mod.file_sha256(p) for p in files}}
    files.append(cache_mod.write_text_atomic(json.dumps(manifest, indent=2, sort_keys=True),
                                             out / MANIFEST))
    return files
