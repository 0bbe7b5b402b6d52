"""A campaign's unit of work: a *chunk* of records of any cars, simulated and estimated.

:func:`plan_chunks` cuts the drawn records into chunks: the records of all vehicles together
(the simulator batches the runs of different cars and perturbation variants itself), sorted by
length so that a batch, integrated up to its longest record, wastes little, at most
:data:`CHUNK_SIMULATED_S` padded simulated seconds and :data:`CHUNK_RECORDS` records each; on
more than one worker a chunk is cut further where that shortens the modelled campaign (the
last chunks no longer leave a worker idle). :func:`chunk_task` runs on a Dask worker: it
simulates the chunk in one call (unless its dataset comes from the cache), applies each
record's sensor fault from the record's seed, and runs the estimators on the chunk's records,
each record with the estimator entries of its own nominal vehicle, so a chunk's estimation
overlaps the next chunk's simulation on the other worker. The client caches each chunk by
content (:func:`chunk_dataset_key`, :func:`chunk_estimate_key`: one dataset entry per chunk and
one estimate entry per estimator identity, which names the vehicle file, and chunk) and scores
each vehicle's records of it (:func:`score_records`).

Nothing a record gets depends on the chunk it is in: the simulator integrates every run
independently of its batch, a record's sensor noise and faults draw from its own seed, and
each estimator starts afresh on each stream.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from study.cache import NOT_SIMULATOR, digest, source_hash
from study.campaign_draw import Record
from study.config import ScoringPolicy, WarmupPolicy
from study.metrics import unreasonable_fraction
from study.outdir import KIND_KEY
from study.provenance import now_utc
from study.scoring import score_all, truth_table
from study.tasks import estimate_streams
from vehicle.channels import SENSOR_NAMES
from vehicle.config import to_mapping
from vehicle.faults import apply_faults
from vehicle.simulate import DEFAULT_DT_S, simulate

#: Most *padded* simulated seconds in one chunk (records x the chunk's longest record): the
#: simulator integrates a batch up to its longest record, and ``simulate`` peaks at about
#: 0.18 MB per simulated run-second (README, "the simulator's batches"), so a chunk needs at
#: most about 1.5 GB on its worker (3 GB on the 2-worker machine), plus its 200 Hz dataset
#: (about 1 MB per 20 s record) on the worker and in this process.
CHUNK_SIMULATED_S = 8000.0
#: Most records in one chunk (the simulator's largest batch, :data:`vehicle.simulate.MAX_BATCH`).
CHUNK_RECORDS = 512
#: Plant cost of one batch step in run-steps: about 290 us per step plus 2.8 us per run in
#: it (``benchmarks/bench_batch.py``: 5.1 and 3.4 us per run-step at batches of 128 and
#: 512). The chunk cost model (:attr:`Chunk.cost`) that the plan minimises.
STEP_COST_RUNS = 100.0
#: Estimation of one simulated second by the five classical estimators, in units of the plan
#: cost (:attr:`Chunk.cost`): a 1,000-record campaign (5.4 h of driving) took 58 s of worker
#: time to estimate and 360 s to simulate at a plan cost of 84,976, i.e. 3.0 ms per driving
#: second against 4.24 ms per cost unit (``benchmarks/bench_campaign.py --records 1000``,
#: per-vehicle chunks). Part of a chunk's modelled work (:attr:`Chunk.work`).
ESTIMATE_COST_PER_S = 0.7


@dataclass(frozen=True)
class Chunk:
    """Records (of one or several cars) simulated together and estimated in one task.

    Attributes
    ----------
    index : int
        Position in the campaign's chunk plan (names the chunk's output files).
    records : tuple of Record
        Longest record first (the plan sorts the records by length); run ``i`` of the
        chunk's dataset is ``records[i]``.
    """

    index: int
    records: tuple[Record, ...]

    @property
    def vehicles(self) -> tuple[str, ...]:
        """The nominal vehicles of the chunk's records, first-seen order."""
        return tuple(dict.fromkeys(r.vehicle for r in self.records))

    def run_ids(self, vehicle: str) -> list[int]:
        """Positions (run ids in the chunk's dataset) of ``vehicle``'s records."""
        return [i for i, r in enumerate(self.records) if r.vehicle == vehicle]

    @property
    def simulated_s(self) -> float:
        """Simulated driving time of the chunk's records [s]."""
        return float(sum(r.scenario.record_duration_s for r in self.records))

    @property
    def padded_s(self) -> float:
        """What the batch integrates: records x the longest record [s]."""
        return len(self.records) * max(r.scenario.record_duration_s for r in self.records)

    @property
    def cost(self) -> float:
        """Relative simulation cost: the longest record x (per-step cost + runs)."""
        longest = max(r.scenario.record_duration_s for r in self.records)
        return float(longest * (STEP_COST_RUNS + len(self.records)))

    @property
    def work(self) -> float:
        """Modelled task time in cost units: simulation plus estimation
        (:data:`ESTIMATE_COST_PER_S`); what orders and places the chunks on the workers."""
        return self.cost + ESTIMATE_COST_PER_S * self.simulated_s


def plan_chunks(records: Sequence[Record], *, max_simulated_s: float = CHUNK_SIMULATED_S,
                max_records: int = CHUNK_RECORDS, workers: int = 1) -> list[Chunk]:
    """Cut the records of all vehicles into chunks at the least cost, balanced over workers.

    A batch is integrated up to its longest record, at a cost per step of about
    :data:`STEP_COST_RUNS` runs plus one per run in it (:attr:`Chunk.cost`), whichever cars
    it holds. So all records are sorted by length (longest first, then draw order) and cut
    into consecutive chunks where the sum of the chunks' costs is least (dynamic programming
    over the cut points), within the bounds: a 20 s record then does not wait for an 85 s
    one in its batch, and short records share large batches. On ``workers > 1`` a chunk is
    then cut in two while that lowers the modelled campaign time,
    the makespan of the chunks' :attr:`Chunk.work` dealt costliest first to the least-loaded
    worker plus the mean work per worker (so a cut that only adds work is not taken): a few
    large chunks would otherwise leave one worker idle at the end.

    Parameters
    ----------
    records : sequence of Record
        The campaign's records (:func:`study.campaign_draw.draw_records`).
    max_simulated_s : float
        Most padded simulated seconds in a chunk, records x its longest record [s] (the
        memory bound; a record longer than this is a chunk alone).
    max_records : int
        Most records in a chunk.
    workers : int
        Workers the chunks are balanced over (1: the least-cost cut only). The plan, and so
        the cache keys, depend on it: a campaign resumed with another number of workers
        recomputes the chunks that changed.

    Returns
    -------
    list of Chunk
        Longest records first.
    """
    if not (isinstance(max_simulated_s, int | float) and max_simulated_s > 0):
        raise ValueError(f"max_simulated_s: expected a positive number of seconds, got "
                         f"{max_simulated_s!r}")
    if not (isinstance(max_records, int) and max_records >= 1):
        raise ValueError(f"max_records: expected an integer >= 1, got {max_records!r}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    recs = sorted(records, key=lambda r: (-r.scenario.record_duration_s, r.index))
    lengths = [r.scenario.record_duration_s for r in recs]
    spans = _least_cost_cuts(lengths, max_simulated_s, max_records)
    if workers > 1:
        spans = _balanced(lengths, spans, workers)
    return [Chunk(k, tuple(recs[i:j])) for k, (i, j) in enumerate(spans)]


def _least_cost_cuts(longest_first: Sequence[float], max_padded_s: float, max_runs: int
                     ) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` covering the sorted lengths at least total chunk cost.

    A chunk ``[i, j)`` costs ``d[i] (STEP_COST_RUNS + j - i)`` (``d[i]`` is its longest) and
    is allowed if ``j - i <= max_runs`` and ``(j - i) d[i] <= max_padded_s`` (or ``j = i + 1``).
    """
    d = np.asarray(longest_first, dtype=float)
    n = d.size
    best = np.zeros(n + 1)  # best[i]: least cost of records i..n-1
    cut = np.zeros(n, dtype=np.int64)
    for i in range(n - 1, -1, -1):
        size = max(1, min(max_runs, n - i, int(max_padded_s // d[i]) if d[i] > 0 else n - i))
        sizes = np.arange(1, size + 1)
        total = d[i] * (STEP_COST_RUNS + sizes) + best[i + sizes]
        k = int(np.argmin(total))  # the first minimum: the smaller chunk on a tie
        best[i], cut[i] = total[k], i + sizes[k]
    spans, i = [], 0
    while i < n:
        spans.append((i, int(cut[i])))
        i = int(cut[i])
    return spans


def _span_work(d: np.ndarray, cum: np.ndarray, i: int, j: int) -> float:
    """:attr:`Chunk.work` of the sorted records ``[i, j)`` (``cum``: cumulative lengths)."""
    return float(d[i] * (STEP_COST_RUNS + j - i) + ESTIMATE_COST_PER_S * (cum[j] - cum[i]))


def _makespan(works: Sequence[float], workers: int) -> float:
    """When the last worker finishes: works dealt costliest first to the least-loaded one."""
    import heapq

    load = [0.0] * workers
    for w in sorted(works, reverse=True):
        heapq.heappush(load, heapq.heappop(load) + w)
    return max(load)


def _balanced(longest_first: Sequence[float], spans: list[tuple[int, int]], workers: int
              ) -> list[tuple[int, int]]:
    """``spans`` with chunks cut in two while that lowers makespan + mean work per worker.

    Greedy: each round takes the one cut that lowers the objective most (each chunk cut
    where its two halves alone have the least objective); stops when none does.
    """
    d = np.asarray(longest_first, dtype=float)
    cum = np.concatenate([[0.0], np.cumsum(d)])
    spans = list(spans)

    def objective(works: list[float]) -> float:
        return _makespan(works, workers) + sum(works) / workers

    works = [_span_work(d, cum, i, j) for i, j in spans]
    current = objective(works)
    while True:
        best = None
        for n, (i, j) in enumerate(spans):
            if j - i < 2:
                continue
            # The cut point: the larger half plus the halves' mean work per worker least
            # (the objective of these two chunks alone).
            ks = np.arange(i + 1, j)
            left = d[i] * (STEP_COST_RUNS + ks - i) + ESTIMATE_COST_PER_S * (cum[ks] - cum[i])
            right = d[ks] * (STEP_COST_RUNS + j - ks) + ESTIMATE_COST_PER_S * (cum[j] - cum[ks])
            k = int(ks[np.argmin(np.maximum(left, right) + (left + right) / workers)])
            trial = works[:n] + [_span_work(d, cum, i, k), _span_work(d, cum, k, j)] + works[
                n + 1:]
            value = objective(trial)
            if value < current - 1e-9 and (best is None or value < best[0]):
                best = (value, n, k, trial)
        if best is None:
            return spans
        current, n, k, works = best
        i, j = spans[n]
        spans[n:n + 1] = [(i, k), (k, j)]


# --- cache keys --------------------------------------------------------------------------
def chunk_dataset_key(chunk: Chunk, vehicle_keys: Mapping[int, str], sensors: Any,
                      fault_keys: Mapping[str, str]) -> str:
    """Cache key of a chunk's simulated, faulted dataset.

    Parameters
    ----------
    chunk : Chunk
    vehicle_keys : mapping
        (vehicle, variant) -> digest of its full truth parameter set.
    sensors : SensorSpec
    fault_keys : mapping
        Fault class -> digest of its full specification.
    """
    return digest({"scenarios": [r.scenario.as_row() for r in chunk.records],
                   "vehicles": [vehicle_keys[(r.vehicle, r.variant)] for r in chunk.records],
                   "faults": [fault_keys[r.fault] if r.fault else None for r in chunk.records],
                   "sensors": to_mapping(sensors), "dt": DEFAULT_DT_S,
                   "simulator": source_hash("vehicle", NOT_SIMULATOR)})


def chunk_estimate_key(identity: Mapping[str, Any], dataset_key: str, vehicle: str) -> str:
    """Cache key of one estimator's estimates of a chunk's records of one nominal vehicle.

    The vehicle is part of the key besides the identity
    (:func:`study.identity.estimator_identity`): an estimator that reads no vehicle file
    (``kinematic``) has the same identity for every car, and a chunk holds records of several.
    """
    return digest({"estimator": identity, "chunk_dataset": dataset_key, "vehicle": vehicle})


def save_chunk_estimates(cache, key: str, name: str, results: Mapping[str, dict[str, Any]]
                         ) -> None:
    """One cache entry for one estimator's successful estimates of a chunk's cells.

    Failed cells are left out (a failure is redone next time, as a study's are).
    """
    ok = {c: r for c, r in results.items() if r["error"] is None}
    if not ok:
        return
    frame = pd.concat([r["frame"] for r in ok.values()], ignore_index=True)
    cache.save_estimate(key, frame, {
        "estimator": name, "cells": list(ok), "rows": [len(r["frame"]) for r in ok.values()],
        "us_per_step": [r["us_per_step"] for r in ok.values()],
        # Each cell's events_ (the spin flags the report counts), where the task gave them.
        "events": [r.get("events") for r in ok.values()],
        "provenance": next(iter(ok.values()))["provenance"]})


def load_chunk_estimates(cache, key: str) -> dict[str, dict[str, Any]]:
    """The cells of a chunk cache entry (cell -> result), empty when absent or damaged."""
    entry = cache.load_estimate(key)
    if entry is None:
        return {}
    frame, meta = entry
    try:
        cells, rows, us = meta["cells"], meta["rows"], meta["us_per_step"]
        if not (len(cells) == len(rows) == len(us) and sum(rows) == len(frame)):
            raise ValueError("cells, rows and timings disagree with the frame")
    except (KeyError, TypeError, ValueError) as exc:
        # Intact bytes but not a chunk entry: a miss like any damaged entry, never fatal.
        cache.invalid.append(f"{cache.estimate_path(key)}: not a chunk entry ({exc}); "
                             "recomputed")
        return {}
    events = meta.get("events")
    if not isinstance(events, list) or len(events) != len(cells):
        events = [None] * len(cells)  # an entry written before events were kept
    out, start = {}, 0
    for cell, n, u, ev in zip(cells, rows, us, events, strict=True):
        out[cell] = {"frame": frame.iloc[start:start + n].reset_index(drop=True),
                     "us_per_step": float(u) if u is not None else math.nan, "error": None,
                     "provenance": meta.get("provenance", {}), "events": ev}
        start += n
    return out


# --- the worker's task -------------------------------------------------------------------
def apply_record_faults(ds, faults: Sequence[Any | None], seeds: Sequence[int]) -> None:
    """Apply run ``i``'s fault (None: none) from ``seeds[i]`` to its 200 Hz sensor channels.

    In place; each sensor column is copied once, however many runs carry a fault.
    """
    if not any(f is not None for f in faults):
        return
    run_id = ds.samples["run_id"].to_numpy()
    t_all = ds.samples["t"].to_numpy()
    cols = {c: ds.samples[c].to_numpy(dtype=float, copy=True) for c in SENSOR_NAMES}
    for i, (fault, seed) in enumerate(zip(faults, seeds, strict=True)):
        if fault is None:
            continue
        rows = np.flatnonzero(run_id == i)
        out = apply_faults(t_all[rows], {c: v[rows][None, :] for c, v in cols.items()},
                           [fault], [seed])
        for c in SENSOR_NAMES:
            cols[c][rows] = out[c][0]
    for c in SENSOR_NAMES:
        ds.samples[c] = cols[c]


def run_slices(samples: pd.DataFrame, n_runs: int) -> list[slice]:
    """Row range of each run (``run_id`` 0..n-1) in samples sorted by run."""
    run_id = samples["run_id"].to_numpy()
    if run_id.size and np.any(np.diff(run_id) < 0):
        raise ValueError("samples: expected rows sorted by run_id")
    edges = np.searchsorted(run_id, np.arange(n_runs + 1))
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def chunk_task(scenarios: Sequence[Any], vehicles: Sequence[Any], sensors: Any,
               faults: Sequence[Any | None], dataset: Any | None,
               jobs: Sequence[tuple[Any, Sequence[int]]]) -> dict[str, Any]:
    """Simulate a chunk (unless ``dataset`` is given) and run estimators on its records.

    Parameters
    ----------
    scenarios : sequence of Scenario
        One per record; ``run_id`` is the position.
    vehicles : sequence of VehicleParams
        The truth vehicle of each record.
    sensors : SensorSpec
    faults : sequence
        Each record's fault (None: none), applied from the record's seed.
    dataset : Dataset or None
        The chunk's dataset from the cache; None simulates it.
    jobs : sequence of (EstimatorEntry, run ids)
        Which estimator entry runs on which records (an entry per estimator and vehicle: a
        record gets the entries of its own nominal vehicle).

    Returns
    -------
    dict
        ``dataset`` (the simulated one, None when it was given), ``estimates`` (per job, in
        order, one :func:`study.tasks.estimate_task` result per job run id), ``simulate_s``
        and ``estimate_s`` (this worker's wall time of each stage [s]).
    """
    t0 = time.perf_counter()
    fresh = dataset is None
    if fresh:
        dataset = simulate(list(scenarios), vehicle=list(vehicles), sensors=sensors, workers=1)
        apply_record_faults(dataset, faults, [s.seed for s in scenarios])
    t1 = time.perf_counter()
    channels = ["t", *(c for c in SENSOR_NAMES if c in dataset.samples.columns)]
    stream_table = dataset.samples[channels]
    slices = run_slices(dataset.samples, len(scenarios))
    estimates = [estimate_streams(entry, [stream_table.iloc[slices[i]] for i in run_ids])
                 for entry, run_ids in jobs]
    return {"dataset": dataset if fresh else None, "estimates": estimates,
            "simulate_s": t1 - t0, "estimate_s": time.perf_counter() - t1}


# --- the client's scoring ----------------------------------------------------------------
def score_records(dataset, run_ids: Sequence[int], records: Sequence[Record], entries,
                  done: Mapping[tuple[str, str], dict[str, Any]], cell_of
                  ) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Metrics, estimates, failures and unreasonable-output fractions of records of a chunk.

    Parameters
    ----------
    dataset : Dataset
        The chunk's dataset.
    run_ids : sequence of int
        The records' runs in it (run ``run_ids[k]`` is ``records[k]``).
    records : sequence of Record
        Records of one nominal vehicle (the one ``entries`` were selected for).
    entries : sequence of EstimatorEntry
    done : mapping
        (estimator, cell) -> an :func:`study.tasks.estimate_task` result, for every pair.
    cell_of : callable
        Record -> its cell name.

    Returns
    -------
    metrics, estimates, failures, unreasonable : DataFrame
        As :func:`study.scoring.score_all` gives them; ``unreasonable`` has ``estimator``,
        ``cell``, ``fraction`` (:func:`unreasonable_fraction`).
    """
    runs = dataset.runs
    run_ids = list(run_ids)
    if not run_ids or len(run_ids) != len(records):
        raise ValueError(f"run_ids: expected one per record ({len(records)}, at least one), "
                         f"got {len(run_ids)}")
    cells = pd.DataFrame({"cell": [cell_of(r) for r in records],
                          "run_id": runs["run_id"].to_numpy()[run_ids],
                          "speed_kmh": runs["speed_kmh"].to_numpy()[run_ids],
                          "mu": runs["mu"].to_numpy()[run_ids]})
    # The records' rows and the columns scoring reads, once: one truth table of them, sliced
    # per record (it is row by row), and the envelope's channels as arrays (per-record
    # frames of every column cost more than the metrics).
    whole = run_slices(dataset.samples, len(runs))
    rows_of = [np.arange(whole[i].start, whole[i].stop) for i in run_ids]
    edges = np.cumsum([0, *(len(r) for r in rows_of)])
    slices = {c: slice(int(a), int(b)) for c, a, b in zip(cells["cell"], edges[:-1], edges[1:],
                                                         strict=True)}
    read = [c for c in ("t", "true_vy", "true_sideslip", "true_vx", "vx", "ay", "yaw_rate")
            if c in dataset.samples.columns]
    samples = dataset.samples[read].iloc[np.concatenate(rows_of)].reset_index(drop=True)
    truth = truth_table(samples)
    truths = {c: truth.iloc[sl].reset_index(drop=True) for c, sl in slices.items()}
    metrics, estimates, failures = score_all(entries, cells, done, truths, WarmupPolicy(),
                                             ScoringPolicy())
    failed = set(zip(failures["estimator"], failures["cell"], strict=True))
    channels = {c: samples[c].to_numpy() for c in ("t", "vx", "ay", "yaw_rate")}
    rows = []
    for e in entries:
        for cell, sl in slices.items():
            res = done[(e.name, cell)]
            if res["error"] is not None or (e.name, cell) in failed:
                continue
            t = channels["t"][sl]
            dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.005
            rows.append({"estimator": e.name, "cell": cell, "fraction": unreasonable_fraction(
                res["frame"]["vy"].to_numpy(), channels["vx"][sl], channels["ay"][sl],
                channels["yaw_rate"][sl], dt)})
    unreasonable = pd.DataFrame(rows, columns=["estimator", "cell", "fraction"])
    return metrics, estimates, failures, unreasonable


def manifest_text(name: str, entries, cells: Sequence[str], files: Mapping[str, str]) -> str:
    """The manifest of a vehicle's part folder (as :func:`study.outputs.write_outputs`)."""
    return json.dumps({KIND_KEY: "study", "study": name, "estimators": [e.name for e in entries],
                       "cells": list(cells), "started": now_utc(), "files": dict(files)},
                      indent=2, sort_keys=True)
