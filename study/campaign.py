"""Monte Carlo campaigns: many records drawn from seeded distributions, scored per estimator.

What a campaign draws from and how (the file format, :func:`draw_records`) is
:mod:`study.campaign_draw`; this module simulates the drawn records and runs the estimators.

The estimators keep their nominal parameters: each record's estimators get the estimator
vehicle file of the record's *nominal* vehicle (``estimators/data/vehicles/<name>.toml``,
identified from that car's J-turn grid), never the perturbed truth.

Batching. Perturbations are drawn per *variant* (``variants_per_vehicle`` of them per
vehicle, variant 0 nominal) and each record picks one. A campaign's unit of work is a *chunk*
(:mod:`study.campaign_chunks`): records of all vehicles and variants together (the simulator
batches the runs itself), sorted by length and cut at the least modelled batch cost, with a
memory bound, and balanced over the workers. Each record is estimated with the estimator
entries of its own nominal vehicle. Sensor faults are applied to each record's 200 Hz channels
after the simulation (:func:`vehicle.faults.apply_faults`, from the record's seed), so they
do not split batches either. No record's result depends on the chunk it is in.

Execution: simulation and estimation run on a Dask cluster — a ``LocalCluster`` on this
machine's cores by default, or the scheduler at ``--scheduler``. One task per chunk simulates
it and runs every estimator on its records, so one worker's estimation overlaps the other's
simulation (:mod:`study.campaign_pipeline`). Every chunk's dataset and each estimator's
estimates of a chunk are cached under ``OUT/.cache`` by content, so an interrupted campaign
resumes; a damaged entry is recomputed.

The report (:mod:`study.campaign_report`) gives error distributions per estimator, the worst
records with what replays each, failure rates per fault class and the rate of physically
unreasonable outputs.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from study import cache as cache_mod
from study.atomic import write_text_atomic
from study.cache import dataset_key, digest
from study.campaign_chunks import CHUNK_SIMULATED_S, apply_record_faults, plan_chunks
from study.campaign_draw import (  # noqa: F401 - the campaign API in one place
    DEFAULT_MANOEUVRES,
    MANOEUVRES,
    ROAD_FEATURES,
    Campaign,
    CampaignSpec,
    Record,
    campaign_label,
    cell_name,
    draw_records,
    fault_classes,
    in_record_order,
    is_campaign_file,
    load_campaign,
    variant_perturbations,
)
from study.campaign_pipeline import Pipeline
from study.campaign_report import write_campaign_outputs
from study.execute import check_scheduler
from study.metrics import (  # noqa: F401 - the envelope lives with the metrics
    ENVELOPE_FLOOR_M_S,
    ENVELOPE_MAX_SIDESLIP_RAD,
    unreasonable_fraction,
)
from study.outdir import KIND_KEY, MANIFEST, OutDirLock, check_cache_dir, check_out_dir
from study.runner import NullProgress, simulate_distributed
from study.tasks import check_estimator_names, check_workers
from vehicle.config import to_mapping
from vehicle.dataset import Dataset
from vehicle.sensors import load_sensor_spec
from vehicle.simulate import DEFAULT_DT_S, simulate


# --- simulation ------------------------------------------------------------------------------
def _group_key(records: Sequence[Record], vp, sensors, faults: Mapping[str, Any]) -> str:
    base = dataset_key([r.scenario for r in records], vp, sensors, DEFAULT_DT_S)
    return digest({"dataset": base, "faults": [
        (r.fault, to_mapping(faults[r.fault]) if r.fault else None) for r in records]})


def _apply_record_faults(ds, records: Sequence[Record], faults: Mapping[str, Any]) -> None:
    apply_record_faults(ds, [faults[r.fault] if r.fault else None for r in records],
                        [r.scenario.seed for r in records])


def simulate_group(records: Sequence[Record], vp, sensors, faults: Mapping[str, Any], cache,
                   *, scheduler: str | None, workers: int | None):
    """Simulate one (vehicle, variant) group, apply each record's fault; cached by content."""
    key = _group_key(records, vp, sensors, faults)
    ds = cache.load_dataset(key)
    if ds is not None:
        return ds, False
    scenarios = [r.scenario for r in records]
    if scheduler is None:
        ds = simulate(scenarios, vehicle=vp, sensors=sensors, workers=workers)
    else:
        ds = simulate_distributed(scenarios, vp, sensors, scheduler)
    _apply_record_faults(ds, records, faults)
    cache.save_dataset(key, ds)
    return ds, True


# --- running ---------------------------------------------------------------------------------
@dataclass
class CampaignResult:
    """Per-record metrics of every estimator, and what the report needs besides."""

    campaign: Campaign
    records: pd.DataFrame  # one row per record: Record.as_row() plus cell name
    metrics: pd.DataFrame  # estimator, cell, metric, value (tidy, as a study's)
    unreasonable: pd.DataFrame  # estimator, cell, fraction of samples outside the envelope
    failures: pd.DataFrame
    stats: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)


def _local_cluster(workers: int | None):
    from distributed import LocalCluster

    n = workers or os.cpu_count() or 1
    return LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                        dashboard_address=":0", silence_logs=40)


def run_campaign(campaign: Campaign, out_dir: str | Path, *,
                 estimators: Sequence[str] | None = None, workers: int | None = None,
                 scheduler: str | None = None, cache_dir: str | Path | None = None,
                 progress=None, chunk_simulated_s: float | None = None) -> CampaignResult:
    """Draw, simulate, estimate and score a campaign; writes the data outputs and report.

    Parameters
    ----------
    campaign : Campaign
        See :func:`load_campaign`.
    out_dir : path
        Output folder (new, empty or one of ours); ``OUT/parts/<vehicle>/`` keeps each
        vehicle's study outputs, ``OUT/.cache`` the cache.
    estimators : sequence of str, optional
        Overrides the campaign's list (None: every registered estimator that can run).
    workers : int, optional
        Worker processes of the local Dask cluster (default: CPU cores). The chunk plan is
        balanced over the workers (:func:`study.campaign_chunks.plan_chunks`), so resuming
        with another number of workers recomputes the chunks that changed.
    scheduler : str, optional
        Address of an existing Dask scheduler (then no local cluster is started).
    cache_dir : path, optional
        Cache folder (default ``OUT/.cache``).
    progress : ProgressHook, optional
        Progress reporting (stages ``simulate`` and ``estimate``, in records and in
        estimates).
    chunk_simulated_s : float, optional
        Most padded simulated seconds (records x the longest record) per chunk, the unit of
        work (default :data:`study.campaign_chunks.CHUNK_SIMULATED_S`, the memory bound); no
        record's result depends on it.
    """
    t0 = time.perf_counter()
    spec = campaign.spec
    chunk_simulated_s = CHUNK_SIMULATED_S if chunk_simulated_s is None else chunk_simulated_s
    names = list(estimators) if estimators is not None else (
        list(campaign.estimators) if campaign.estimators is not None else None)
    check_workers(workers)
    check_out_dir(out_dir, "campaign")
    if cache_dir is not None:
        check_cache_dir(cache_dir)
    if names is not None:
        check_estimator_names(names)
    threads = check_scheduler(scheduler) if scheduler is not None else None
    out_dir = Path(out_dir)
    with OutDirLock(out_dir, kind="campaign"):
        # Every check (vehicles, sensors, fault classes, estimators, part folders) before the
        # manifest: a campaign refused leaves an old folder's manifest as it was.
        prepared = _prepare(campaign, out_dir, names, workers=workers, threads=threads,
                            cache_dir=cache_dir, progress=progress,
                            chunk_simulated_s=chunk_simulated_s)
        # The manifest next: the folder is ours from now on, so an interrupted campaign
        # resumes into it (the parts and the cache are already there).
        write_text_atomic(json.dumps({KIND_KEY: "campaign", "campaign": campaign.name,
                                      "source": campaign_label(campaign.source),
                                      "n_records": spec.n_records, "seed": spec.seed},
                                     indent=2, sort_keys=True), out_dir / MANIFEST)
        return _run(campaign, out_dir, prepared, workers=workers, scheduler=scheduler, t0=t0,
                    chunk_simulated_s=chunk_simulated_s)


def _prepare(campaign, out_dir: Path, names, *, workers, threads, cache_dir, progress,
             chunk_simulated_s):
    """Draw the records and plan the work: everything that can refuse the campaign.

    Returns ``(records, chunks, n_workers, cache, pipeline)``; writes nothing.
    """
    spec = campaign.spec
    records = draw_records(spec)
    faults = fault_classes(spec.faults_from) if spec.p_fault > 0 else {}
    sensors = load_sensor_spec(spec.sensors)
    # The plan is balanced over the workers that will run it (a few large chunks would
    # leave one idle at the end).
    n_workers = max(1, threads) if threads is not None else (workers or os.cpu_count() or 1)
    chunks = plan_chunks(records, max_simulated_s=chunk_simulated_s, workers=n_workers)
    cache = cache_mod.StudyCache(cache_dir or out_dir / ".cache")
    pipeline = Pipeline(campaign, out_dir, names, cache, sensors, faults, chunks,
                        progress or NullProgress())
    return records, chunks, n_workers, cache, pipeline


def _run(campaign, out_dir: Path, prepared, *, workers, scheduler, t0, chunk_simulated_s):
    records, chunks, n_workers, cache, pipeline = prepared
    spec = campaign.spec
    cluster = None
    if scheduler is None:
        cluster = _local_cluster(workers)
        address = cluster.scheduler_address
    else:
        address = scheduler
    try:
        pipeline.run(address, expect_threads=n_workers)
    finally:
        if cluster is not None:
            cluster.close()
    t_report = time.perf_counter()
    result = CampaignResult(
        campaign=campaign, records=pd.DataFrame([r.as_row() | {"cell": cell_name(r)}
                                                 for r in records]),
        metrics=in_record_order(pd.concat(pipeline.metrics, ignore_index=True), records),
        unreasonable=in_record_order(pd.concat(pipeline.unreasonable, ignore_index=True),
                                     records),
        failures=in_record_order(pd.concat(pipeline.failures, ignore_index=True), records),
        stats={"n_records": len(records), "simulated": pipeline.simulated,
               "chunks": len(chunks), "chunk_simulated_s": chunk_simulated_s,
               "plan_workers": n_workers,
               "stage_s": pipeline.stage_s,
               "cache_invalid": list(cache.invalid),
               "scheduler": scheduler or f"LocalCluster({workers or os.cpu_count() or 1})"},
        provenance={"campaign": campaign_label(campaign.source), "seed": spec.seed,
                    "spec": to_mapping(spec)})

    result.stats["wall_s"] = time.perf_counter() - t0
    write_campaign_outputs(result, out_dir)
    pipeline.stage_s["report"] = time.perf_counter() - t_report
    result.stats["wall_s"] = time.perf_counter() - t0
    return result


def _concat(parts):
    """One dataset of a vehicle's groups, run ids renumbered in order."""
    runs, samples, offset = [], [], 0
    for group, ds in parts:
        r = ds.runs.copy()
        s = ds.samples.copy()
        r["run_id"] += offset
        s["run_id"] += offset
        r["record"] = [g.index for g in group]
        r["fault"] = [g.fault or "none" for g in group]
        runs.append(r)
        samples.append(s)
        offset += len(group)
    return Dataset(runs=pd.concat(runs, ignore_index=True),
                   samples=pd.concat(samples, ignore_index=True), attrs=dict(parts[0][1].attrs))
