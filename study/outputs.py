"""A run's data outputs and its provenance record.

:func:`write_outputs` writes ``metrics.csv``, ``metrics.parquet``, ``estimates.parquet``,
``timings.csv`` and the manifest, atomically and only into a folder that may be written
(:func:`study.outdir.check_out_dir`); :func:`run_provenance` is the provenance of a run.

What differs from one run of the same code and data to the next (the compute cost per step, the
start time, the machine) is kept out of ``metrics.*`` and the manifest: it goes to
``timings.csv`` here and ``timings.md`` (:func:`study.report.write_report`), which
``reports/.gitignore`` leaves out, so rerunning the reference study leaves a clean checkout.
"""

from __future__ import annotations

import json
from pathlib import Path

from study import cache as cache_mod
from study.execute import default_workers
from study.outdir import KIND_KEY, MANIFEST, check_out_dir
from study.provenance import git_commit, machine, now_utc, package_version
from study.result import StudyResult
from study.tasks import CELL_PREFIX

#: Metrics that are timings (they differ from run to run): ``timings.csv``, not ``metrics.*``.
TIMING_METRICS = ("us_per_step",)
#: The run's timings (tidy, as ``metrics.csv``) and its record (``study.report``): not committed.
TIMINGS_CSV = "timings.csv"
TIMINGS_MD = "timings.md"


def run_provenance(entries, done, ds_hash, dataset, extra, workers, scheduler):
    """The provenance record of a run: code, machine, data, and each (resolved) estimator."""
    est_info = {}
    for e in entries:
        info = {"class": f"{e.cls.__module__}.{e.cls.__qualname__}",
                "params": e.resolved_params, "oracle": bool(e.oracle)}
        if e.cell_params:  # each cell's value: the run's "cell_params"
            info["params"] = {**e.resolved_params,
                              **{p: f"{CELL_PREFIX}{q}" for p, q in e.cell_params.items()}}
            info["cell_params"] = dict(e.cell_params)
        runtime = next((r["provenance"] for (n, _), r in done.items()
                        if n == e.name and r.get("provenance")), {})
        if runtime:
            info["provenance"] = runtime
        n_par = e.parameter_count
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


def write_outputs(result: StudyResult, out_dir: str | Path, kind: str = "study") -> list[Path]:
    """Write ``metrics.csv``, ``metrics.parquet``, ``estimates.parquet``, ``timings.csv`` and
    the manifest.

    Each file is written atomically, and only into a folder that is new, empty or one of ours
    of the same kind (:func:`study.outdir.check_out_dir`); the manifest
    (:data:`study.outdir.MANIFEST`) marks the folder as a ``kind`` output folder. The timing
    rows (:data:`TIMING_METRICS`) go to :data:`TIMINGS_CSV` only, so every other file is the
    same bytes on a rerun.

    Parameters
    ----------
    result : StudyResult
        What to write.
    out_dir : path
        The output folder.
    kind : {"study", "logs"}
        The kind of run, recorded in the manifest.
    """
    out = check_out_dir(out_dir, kind)
    timing = result.metrics["metric"].isin(TIMING_METRICS)
    metrics = result.metrics[~timing].reset_index(drop=True)
    files = [cache_mod.write_csv_atomic(metrics, out / "metrics.csv"),
             cache_mod.write_parquet_atomic(metrics, out / "metrics.parquet"),
             cache_mod.write_parquet_atomic(result.estimates, out / "estimates.parquet")]
    cache_mod.write_csv_atomic(result.metrics[timing].reset_index(drop=True), out / TIMINGS_CSV)
    manifest = {KIND_KEY: kind, "study": result.name,
                "estimators": [e.name for e in result.estimators],
                "cells": [str(c) for c in result.cells["cell"]],
                "files": {p.name: cache_mod.file_sha256(p) for p in files}}
    files.append(cache_mod.write_text_atomic(json.dumps(manifest, indent=2, sort_keys=True),
                                             out / MANIFEST))
    return files
