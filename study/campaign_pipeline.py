"""The client's side of a Monte Carlo campaign (:mod:`study.campaign`): one pipeline of chunks.

The unit of work, its cache keys and its scoring are :mod:`study.campaign_chunks`; this module
keeps the cluster busy with them and writes each vehicle's part folder
(``OUT/parts/<vehicle>/``: ``metrics.csv``, ``metrics.parquet``, the manifest, and
``estimates.parquet/``, a folder of one parquet file per chunk holding records of the vehicle
that ``pandas.read_parquet`` reads as one table).
"""

from __future__ import annotations

import time
import uuid
from pathlib import Path
from typing import Any

import pandas as pd

from study.atomic import (
    file_sha256,
    string_columns,
    write_csv_atomic,
    write_parquet_atomic,
    write_table_atomic,
    write_text_atomic,
)
from study.cache import digest
from study.campaign_chunks import (
    ESTIMATE_COST_PER_S,
    chunk_dataset_key,
    chunk_estimate_key,
    load_chunk_estimates,
    manifest_text,
    save_chunk_estimates,
    score_records,
)
from study.campaign_chunks import chunk_task as _chunk_task
from study.campaign_draw import cell_name, in_record_order, variant_perturbations
from study.outdir import MANIFEST, check_out_dir
from study.tasks import select_estimators
from vehicle.channels import SENSOR_NAMES
from vehicle.config import to_mapping
from vehicle.params import load_vehicle
from vehicle.perturb import perturb


class Pipeline:
    """The client's side of a campaign: cache look-ups, the task window, scoring, outputs.

    Chunks whose dataset is not cached go to the cluster as one task each (simulate, then
    every estimator on every record, each record with its nominal vehicle's estimator
    entries, :func:`study.campaign_chunks.chunk_task`). At most two tasks per worker and one
    more are in flight, so each worker always has its next chunk queued while the memory of
    datasets in transit stays bounded; each task goes to the worker with the least modelled
    work in flight (:attr:`study.campaign_chunks.Chunk.work`), as the plan's balance assumes.
    Chunks whose dataset is cached are scored here (their missing estimates, if any, computed
    on the cluster first). Every finished chunk is cached at once (its dataset and one
    estimate entry per estimator identity and vehicle), then each vehicle's records of it
    are scored and written to that vehicle's part folder.
    """

    def __init__(self, campaign, out_dir: Path, names, cache, sensors, faults, chunks,
                 progress) -> None:
        spec = campaign.spec
        self.campaign, self.out_dir, self.cache = campaign, out_dir, cache
        self.sensors, self.chunks, self.progress = sensors, chunks, progress
        self.faults = faults
        fault_keys = {k: digest(to_mapping(f)) for k, f in faults.items()}
        # Truth per (vehicle, variant); estimator entries and identities per nominal vehicle.
        self.truth: dict[tuple[str, int], Any] = {}
        self.entries: dict[str, list] = {}
        idents: dict[str, dict[str, Any]] = {}
        vehicles = list(dict.fromkeys(r.vehicle for c in chunks for r in c.records))
        for vehicle in vehicles:
            nominal = load_vehicle(vehicle)
            perts = variant_perturbations(spec, vehicle)
            variants = sorted({r.variant for c in chunks for r in c.records
                               if r.vehicle == vehicle})
            for v in variants:
                self.truth[(vehicle, v)] = perturb(nominal, perts[v])
            entries, _ = select_estimators(names, None, channels=SENSOR_NAMES,
                                           study_defaults={"vehicle": vehicle,
                                                           "sensor_spec": spec.sensors})
            self.entries[vehicle] = entries
            idents[vehicle] = {e.name: e.identity for e in entries}
            check_out_dir(self._part(vehicle), "study")
        vkeys = {k: digest(to_mapping(vp)) for k, vp in self.truth.items()}
        self.keys: dict[int, str] = {}
        self.est_keys: dict[int, dict[tuple[str, str], str]] = {}
        for c in chunks:
            self.keys[c.index] = chunk_dataset_key(c, vkeys, sensors, fault_keys)
            self.est_keys[c.index] = {(v, n): chunk_estimate_key(i, self.keys[c.index], v)
                                      for v in c.vehicles for n, i in idents[v].items()}
        self.metrics: list[pd.DataFrame] = []
        self.unreasonable: list[pd.DataFrame] = []
        self.failures: list[pd.DataFrame] = []
        self.part_files: dict[str, dict[str, str]] = {v: {} for v in vehicles}
        self.part_metrics: dict[str, list[pd.DataFrame]] = {v: [] for v in vehicles}
        self.simulated = 0
        self.stage_s = {"simulate_workers": 0.0, "estimate_workers": 0.0, "cache_read": 0.0,
                        "cache_write": 0.0, "score": 0.0, "outputs": 0.0, "workers": 0,
                        "tasks_wall": 0.0}

    def _part(self, vehicle: str) -> Path:
        return self.out_dir / "parts" / vehicle

    def _add(self, stage: str, since: float) -> float:
        now = time.perf_counter()
        self.stage_s[stage] += now - since
        return now

    # --- the loop ------------------------------------------------------------------------
    def run(self, address: str, expect_threads: int = 1) -> None:
        """Run every chunk on the cluster at ``address`` and write the part folders.

        Parameters
        ----------
        address : str
            The Dask scheduler.
        expect_threads : int
            Worker threads the plan was balanced for: waited for (at most
            :data:`WAIT_WORKERS_S`) before the first task is placed, since tasks go to named
            workers and one that registers late would get none of the first window.
        """
        from collections import deque

        from distributed import Client, as_completed

        n_est = sum(len(self.entries[r.vehicle]) for c in self.chunks for r in c.records)
        self.progress.start("simulate", sum(len(c.records) for c in self.chunks))
        self.progress.start("estimate", n_est)
        for vehicle in self.part_files:
            self._start_part(vehicle)
        has = {c.index: self.cache.has_dataset(self.keys[c.index]) for c in self.chunks}
        # Costliest chunks first (Chunk.work: simulation and estimation modelled), each to the
        # least-loaded worker: the workers then finish together instead of one waiting on the
        # last long chunk (the plan's balance, campaign_chunks._balanced, assumes this).
        to_simulate = deque(sorted((c for c in self.chunks if not has[c.index]),
                                   key=lambda c: -c.work))
        cached = deque(c for c in self.chunks if has[c.index])
        t_start = time.perf_counter()
        with Client(address, set_as_default=False) as client:
            deadline = time.monotonic() + WAIT_WORKERS_S
            while (sum(client.nthreads().values()) < expect_threads
                   and time.monotonic() < deadline):
                time.sleep(0.1)
            threads = {w: max(1, n) for w, n in client.nthreads().items()}
            n_workers = max(1, sum(threads.values()))
            self.stage_s["workers"] = n_workers
            window = 2 * n_workers + 1
            done = as_completed(loop=client.loop)
            in_flight: dict[str, tuple] = {}
            load = dict.fromkeys(threads, 0.0)  # modelled work in flight per worker

            def submit(chunk, dataset, held) -> None:
                jobs = self._jobs(chunk, held)
                work = chunk.work if dataset is None else ESTIMATE_COST_PER_S * chunk.simulated_s
                # Among the workers there now: one that joined since is placed too; the tasks
                # of one that left are moved by the scheduler (the placement is loose).
                now = {w: max(1, n) for w, n in client.nthreads().items()}
                threads.update(now)
                for w in now:
                    load.setdefault(w, 0.0)
                worker = min(now, key=lambda w: load[w] / now[w]) if now else None
                fut = client.submit(_chunk_task, *self._task_args(chunk, dataset, jobs),
                                    pure=False,
                                    workers=[worker] if worker else None,
                                    allow_other_workers=True,
                                    key=f"campaign-chunk{chunk.index}-{uuid.uuid4().hex[:12]}")
                if worker:
                    load[worker] += work
                in_flight[fut.key] = (fut, chunk, dataset, held, jobs, worker, work)
                done.add(fut)

            def top_up() -> None:
                while to_simulate and len(in_flight) < window:
                    submit(to_simulate.popleft(), None, {})

            def collect(fut) -> None:
                _, chunk, dataset, held, jobs, worker, work = in_flight.pop(fut.key)
                if worker in load:
                    load[worker] -= work
                out = fut.result()
                self.stage_s["simulate_workers"] += out["simulate_s"]
                self.stage_s["estimate_workers"] += out["estimate_s"]
                if dataset is None:
                    dataset = out["dataset"]
                    t = time.perf_counter()
                    self.cache.save_dataset(self.keys[chunk.index], dataset)
                    self._add("cache_write", t)
                    self.simulated += len(chunk.records)
                    self.progress.advance("simulate", len(chunk.records))
                self._finish(chunk, dataset, held, jobs, out["estimates"])

            try:
                top_up()
                # Chunks with a cached dataset are scored here meanwhile; those that miss
                # estimates share the window with the simulations.
                while cached:
                    if done.has_ready():
                        for fut in done.next_batch(block=False):
                            collect(fut)
                    top_up()
                    chunk = cached.popleft()
                    dataset, held = self._load(chunk)
                    if dataset is None:  # damaged since the look-up: simulate it
                        to_simulate.append(chunk)
                        top_up()
                    elif self._jobs(chunk, held):
                        while len(in_flight) >= window:  # its dataset travels: keep the bound
                            collect(next(done))
                        submit(chunk, dataset, held)
                    else:
                        self._finish(chunk, dataset, held, [], [])
                for fut in done:
                    collect(fut)
                    top_up()
            finally:
                client.cancel([f for f, *_ in in_flight.values()])
        self.stage_s["tasks_wall"] = time.perf_counter() - t_start
        for vehicle in self.part_files:
            self._end_part(vehicle)

    def _jobs(self, chunk, held) -> list[tuple[str, Any, list[int]]]:
        """(vehicle, estimator entry, the run ids it still has to estimate) of a chunk.

        Each record gets the entries of its own nominal vehicle; without ``held`` every
        entry estimates every record of its vehicle.
        """
        jobs = []
        for vehicle in chunk.vehicles:
            ids = chunk.run_ids(vehicle)
            for e in self.entries[vehicle]:
                have = held.get((vehicle, e.name), {})
                todo = [i for i in ids if cell_name(chunk.records[i]) not in have]
                if todo:
                    jobs.append((vehicle, e, todo))
        return jobs

    def _task_args(self, chunk, dataset, jobs) -> tuple:
        """Arguments of :func:`study.campaign_chunks.chunk_task`."""
        return ([r.scenario for r in chunk.records],
                [self.truth[(r.vehicle, r.variant)] for r in chunk.records],
                self.sensors, [self.faults[r.fault] if r.fault else None
                               for r in chunk.records], dataset,
                [(e, ids) for _, e, ids in jobs])

    # --- per chunk -------------------------------------------------------------------------
    def _load(self, chunk):
        """The chunk's cached dataset (None if damaged) and its cached estimates."""
        t = time.perf_counter()
        dataset = self.cache.load_dataset(self.keys[chunk.index])
        held = {}
        if dataset is not None:
            held = {key: load_chunk_estimates(self.cache, est_key)
                    for key, est_key in self.est_keys[chunk.index].items()}
            self.progress.advance("simulate", len(chunk.records))
        self._add("cache_read", t)
        return dataset, held

    def _finish(self, chunk, dataset, held, jobs, estimates) -> None:
        """Cache the chunk's new estimates; score each vehicle's records, write its part."""
        new: dict[tuple[str, str], dict[str, Any]] = {}
        for (vehicle, e, ids), results in zip(jobs, estimates, strict=True):
            new[(vehicle, e.name)] = dict(zip((cell_name(chunk.records[i]) for i in ids),
                                              results, strict=True))
        name = f"chunk-{chunk.index:05d}.parquet"
        for vehicle in chunk.vehicles:
            t = time.perf_counter()
            entries = self.entries[vehicle]
            ids = chunk.run_ids(vehicle)
            records = [chunk.records[i] for i in ids]
            cells = [cell_name(r) for r in records]
            done: dict[tuple[str, str], dict[str, Any]] = {}
            for e in entries:
                have = dict(held.get((vehicle, e.name), {}))
                if (vehicle, e.name) in new:
                    have.update(new[(vehicle, e.name)])
                    save_chunk_estimates(self.cache, self.est_keys[chunk.index][(vehicle,
                                                                                 e.name)],
                                         e.name, have)
                for c in cells:
                    done[(e.name, c)] = have[c]
            t = self._add("cache_write", t)
            metrics, frames, failures, unreasonable = score_records(
                dataset, ids, records, entries, done, cell_name)
            t = self._add("score", t)
            self.metrics.append(metrics)
            self.part_metrics[vehicle].append(metrics)
            self.failures.append(failures)
            self.unreasonable.append(unreasonable)
            path = _write_estimates(frames, self._part(vehicle) / ESTIMATES_DIR / name)
            self.part_files[vehicle][f"{ESTIMATES_DIR}/{name}"] = file_sha256(path)
            self._add("outputs", t)
            self.progress.advance("estimate", len(entries) * len(records))

    # --- the per-vehicle part folders ------------------------------------------------------
    def _start_part(self, vehicle: str) -> None:
        import shutil

        part = self._part(vehicle)
        part.mkdir(parents=True, exist_ok=True)
        # The manifest first (the folder is ours), then a clean estimates folder: chunk files
        # of an earlier run with another chunking must not linger.
        write_text_atomic(manifest_text(f"{self.campaign.name}/{vehicle}",
                                        self.entries[vehicle], [], {}), part / MANIFEST)
        est = part / ESTIMATES_DIR
        if est.is_file():  # the single file of earlier versions
            est.unlink()
        shutil.rmtree(est, ignore_errors=True)
        est.mkdir()

    def _end_part(self, vehicle: str) -> None:
        t = time.perf_counter()
        part = self._part(vehicle)
        recs = sorted((r for c in self.chunks for r in c.records if r.vehicle == vehicle),
                      key=lambda r: r.index)
        metrics = in_record_order(pd.concat(self.part_metrics[vehicle], ignore_index=True), recs)
        cells = [cell_name(r) for r in recs]
        files = dict(self.part_files[vehicle])
        for p in (write_csv_atomic(metrics, part / "metrics.csv"),
                  write_parquet_atomic(metrics, part / "metrics.parquet")):
            files[p.name] = file_sha256(p)
        write_text_atomic(manifest_text(f"{self.campaign.name}/{vehicle}",
                                        self.entries[vehicle], cells, files), part / MANIFEST)
        self._add("outputs", t)


#: Most seconds a campaign waits for the workers its plan was balanced for to register.
WAIT_WORKERS_S = 60.0

#: A vehicle's estimates in its part folder: one parquet file per chunk in this folder
#: (``pandas.read_parquet`` reads the folder as one table).
ESTIMATES_DIR = "estimates.parquet"


def _write_estimates(frame: pd.DataFrame, path: Path) -> Path:
    """A chunk's estimates as Parquet, atomically; dictionary encoding for the name columns only.

    The float columns do not repeat: dictionary-encoding them (pyarrow's default) made the
    write about 4 times slower and the file larger (measured on a chunk's estimates). One
    conversion thread: the client shares the cores with the workers.
    """
    import pyarrow as pa

    table = pa.Table.from_pandas(frame, preserve_index=False, nthreads=1)
    return write_table_atomic(table, path, use_dictionary=string_columns(table))
