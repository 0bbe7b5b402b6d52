"""The study's simulated dataset: from the cache, or simulated locally or on a Dask cluster."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from study import cache as cache_mod
from study import execute
from study.config import Study
from study.result import NullProgress, ProgressHook
from vehicle.params import load_vehicle
from vehicle.sensors import load_sensor_spec
from vehicle.simulate import DEFAULT_DT_S, Dataset, simulate


def default_cache_dir(out_dir: str | Path) -> Path:
    """The cache folder of an output folder: ``<out>/.cache``."""
    return Path(out_dir) / ".cache"


# --- simulation --------------------------------------------------------------------------
def _simulate_part(scenarios: list, vehicle, sensors) -> Any:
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
    vehicle : VehicleParams or sequence of VehicleParams
        Plant parameters, or one set per scenario (e.g. perturbed truth vehicles; each part
        gets its runs' sets).
    sensors : SensorSpec
    scheduler : str
        Dask scheduler address.
    parts : int, optional
        Number of parts (default: one per worker thread of the cluster, at most one a run).
    progress : callable, optional
        Called with the number of runs just finished.
    """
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

    per_run = isinstance(vehicle, list | tuple)
    if per_run and len(vehicle) != len(scenarios):
        raise ValueError(f"vehicle: expected one VehicleParams per scenario ({len(scenarios)}),"
                         f" got {len(vehicle)}")
    execute.run_tasks(_simulate_part, [([scenarios[j] for j in idx],
                                        [vehicle[j] for j in idx] if per_run else vehicle,
                                        sensors) for idx in index],
                      on_done, scheduler=scheduler)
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
    progress = progress or NullProgress()
    vp = load_vehicle(study.vehicle)
    spec = load_sensor_spec(study.sensors)
    if not study.uniform:
        return _simulate_cells(study, cache, spec, workers=workers, scheduler=scheduler,
                               progress=progress)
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


def _simulate_cells(study: Study, cache: cache_mod.StudyCache, spec, *, workers, scheduler,
                    progress: ProgressHook):
    """:func:`simulate_cached` for a study whose cells have cars or faults of their own.

    Cells are simulated in groups of one (vehicle, faults), each group with the study's sensor
    spec plus the group's fault layers (so a faulty cell's base sensor noise is its clean
    twin's of the same seed), and merged in cell order; the cache key is that of the groups.
    """
    groups: dict[tuple[str, tuple], list[int]] = {}
    for i, c in enumerate(study.cells):
        groups.setdefault((study.cell_vehicle(c), c.faults), []).append(i)
    plan = []
    for (vehicle, faults), idx in groups.items():
        vp = load_vehicle(vehicle)
        g_spec = dataclasses.replace(spec, faults=(*spec.faults, *faults))
        scenarios = [study.cells[i].scenario for i in idx]
        plan.append((idx, scenarios, vp, g_spec,
                     cache_mod.dataset_key(scenarios, vp, g_spec, DEFAULT_DT_S)))
    key = cache_mod.digest({"cells": [(idx, k) for idx, *_, k in plan]})
    progress.start("simulate", len(study.cells))
    cached = cache.load_dataset(key)
    if cached is not None:
        progress.advance("simulate", len(study.cells))
        return cached, key, False
    runs, samples, attrs = [], [], {}
    for idx, scenarios, vp, g_spec, _ in plan:
        if scheduler is None:
            ds = simulate(scenarios, vehicle=vp, sensors=g_spec, workers=workers,
                          progress=lambda k: progress.advance("simulate", k))
        else:
            ds = simulate_distributed(scenarios, vp, g_spec, scheduler,
                                      progress=lambda k: progress.advance("simulate", k))
        ids = np.asarray(idx, dtype=np.int64)
        r, s_ = ds.runs.copy(), ds.samples.copy()
        r["run_id"] = ids[r["run_id"].to_numpy()]
        s_["run_id"] = ids[s_["run_id"].to_numpy()]
        r["vehicle"] = vp.name
        r["faults"] = ",".join(getattr(f, "kind", "") for f in g_spec.faults) or "none"
        runs.append(r)
        samples.append(s_)
        attrs = attrs or dict(ds.attrs)
    run_tab = pd.concat(runs).sort_values("run_id", kind="stable").reset_index(drop=True)
    sample_tab = (pd.concat(samples).sort_values("run_id", kind="stable")
                  .reset_index(drop=True))
    attrs["vehicle"] = ",".join(dict.fromkeys(vp.name for _, _, vp, *_ in plan))
    ds = Dataset(runs=run_tab, samples=sample_tab, attrs=attrs)
    ds.attrs.update(vehicle_source=study.vehicle, sensors_source=study.sensors)
    cache.save_dataset(key, ds)
    return ds, key, True
