"""Batch simulation: many runs integrated together, recorded, turned into sensor streams.

Runs of any manoeuvres, roads, cars and perturbed variants (:mod:`vehicle.batch_params`) are
integrated as one batch with a fixed step
(:data:`DEFAULT_DT_S` = 1 ms, semi-implicit Euler, see :mod:`vehicle.plant`). The plant's ideal
sensor signals are recorded at every step (1 kHz) and handed to
:func:`vehicle.sensors.measure`, which produces the 200 Hz sensor channels; truth channels are
recorded at the 200 Hz output instants directly.
"""

from __future__ import annotations

import copy
import math
import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from vehicle import __version__
from vehicle.batch_params import batch_key, per_run_vehicles
from vehicle.channels import SENSOR_NAMES, TRUTH_NAMES, WHEEL_SPEED_NAMES
from vehicle.dataset import Dataset
from vehicle.driver import SpeedController
from vehicle.manoeuvres import Scenario, make_program
from vehicle.memory import BATCH_BYTES_PER_RUN_S, DATASET_BYTES_PER_RUN_S, check_fits
from vehicle.params import VehicleParams, load_vehicle
from vehicle.plant import TCU_PERIOD_S, Plant
from vehicle.powertrain import REVERSE_GEAR
from vehicle.road import RoadBatch
from vehicle.sensors import SensorSpec, load_sensor_spec, measure

__all__ = ["DEFAULT_DT_S", "BatchResult", "Dataset", "SimulationError", "simulate",
           "simulate_batch"]

DEFAULT_DT_S = 0.001
OUTPUT_RATE_HZ = 200.0
MAX_BATCH = 512

#: Diagnostics kept at 200 Hz by :func:`simulate_batch` (not part of the dataset contract).
DIAGNOSTICS = ("x_m", "y_m", "yaw_rad", "ay_m_s2", "ay_cog_m_s2", "ax_m_s2", "roll_rate_rad_s",
               "engine_speed_rad_s", "gear", "throttle", "brake", "steering_wheel_angle",
               "wheel_speed_min_rad_s", "fz_min_n")


class SimulationError(RuntimeError):
    """A run left the plant's valid domain (non-finite state); names the scenario."""


@dataclass
class BatchResult:
    """Raw result of one batch: 200 Hz truth and diagnostics, 1 kHz ideal sensor signals."""

    scenarios: list[Scenario]
    t: np.ndarray  # (n_out,) s at 200 Hz
    truth: dict[str, np.ndarray]  # (n_runs, n_out)
    diagnostics: dict[str, np.ndarray]  # (n_runs, n_out)
    ideal: dict[str, np.ndarray]  # (n_runs, n_steps + 1) at 1/dt
    t_ideal: np.ndarray
    metadata: dict[str, np.ndarray] = field(default_factory=dict)


def simulate_batch(
    scenarios: Sequence[Scenario],
    vehicle: VehicleParams | Sequence[VehicleParams],
    dt: float = DEFAULT_DT_S,
) -> BatchResult:
    """Integrate one batch of runs: any manoeuvres, roads, cars and perturbed variants.

    Runs of different record lengths are integrated together up to the longest one; each
    run's record is valid up to its own ``record_duration_s`` (the plant is causal and every
    run is independent of the others, so the extra steps change nothing before that).

    Parameters
    ----------
    scenarios : sequence of Scenario
        Runs to integrate together.
    vehicle : VehicleParams or sequence of VehicleParams
        The plant's parameters, shared or one set per run; per-run sets must share what
        :func:`vehicle.batch_params.batch_key` names (a ValueError names the parameter).
    dt : float
        Integration step, s; must divide the 200 Hz output interval.

    Raises
    ------
    SimulationError
        If a run's state becomes non-finite (the message names the scenario).
    """
    scenarios = list(scenarios)
    every = round(1.0 / (OUTPUT_RATE_HZ * dt))
    if not np.isclose(every * dt * OUTPUT_RATE_HZ, 1.0):
        raise ValueError(f"dt: expected a divisor of {1 / OUTPUT_RATE_HZ} s, got {dt}")
    duration = max(s.record_duration_s for s in scenarios)
    n_steps = int(round(duration / dt))
    n = len(scenarios)
    if not isinstance(vehicle, VehicleParams):  # (one shared set keeps the single-car path)
        vehicle = per_run_vehicles(vehicle, n)
    plant = Plant(vehicle)
    program = make_program(scenarios, vehicle)
    mu = np.array([s.mu for s in scenarios])
    road = RoadBatch([s.road for s in scenarios], mu, plant.wheel_x, plant.wheel_y)
    # A batch of flat roads takes the plant's flat path (the bits of every earlier dataset);
    # with a tilted road in the batch every run takes the tilted path, whose arithmetic on a
    # flat road (gravity (0, 0, g)) gives the same bits (tests/vehicle/test_batch_params.py).
    gravity = None if road.flat else (road.g_plane_x, road.g_plane_y, road.g_normal)
    mu_now = mu
    state, throttle0 = plant.cruise_point(program.initial_speed(), gravity)
    speed_ctl = SpeedController(n, initial_throttle=throttle0)
    launch = program.full_throttle()
    # Reversing runs stand in reverse gear from the start (the driver selected it at rest);
    # their speed controller works along the gear's direction, and holds the car firmly on
    # the brake while it should stand (before moving off and after the stop).
    reverse = program.reverse_gear()
    direction = firm_hold = None
    if reverse.any():
        state.gear = np.where(reverse, REVERSE_GEAR, state.gear)
        direction = np.where(reverse, -1.0, 1.0)
        firm_hold = reverse
    # Pedal override: from its release time on a run coasts, both pedals released (the sine
    # with dwell; the speed controller is ignored, so even downhill it does not brake).
    release = program.throttle_release_s()
    released = bool(np.isfinite(release).any())

    n_out = n_steps // every + 1
    tcu_every = max(1, round(TCU_PERIOD_S / dt))
    ideal_names = SENSOR_NAMES[:-1]  # everything but vx, which the ESP estimates
    ideal = {k: np.empty((n, n_steps + 1), dtype=np.float32) for k in ideal_names}
    truth = {k: np.empty((n, n_out)) for k in TRUTH_NAMES}
    diag = {k: np.empty((n, n_out)) for k in DIAGNOSTICS}

    for k in range(n_steps + 1):
        t = k * dt
        sw, target = program.controls(t, state, dt)
        throttle, brake = speed_ctl(target, state.vx_m_s, dt, direction, firm_hold)
        if launch.any():
            throttle = np.where(launch & (state.vx_m_s < target), 1.0, throttle)
        if released:
            coast = t >= release
            throttle = np.where(coast, 0.0, throttle)
            brake = np.where(coast, 0.0, brake)
        # Plant.step rebinds (never mutates) the state arrays: a shallow copy keeps t_k's state.
        s0 = copy.copy(state)
        if not road.uniform:
            mu_now = road.wheel_mu(t, state.x_m, state.y_m, state.yaw_rad)
        out = plant.step(state, sw, throttle, brake, mu_now, dt, tcu_due=k % tcu_every == 0,
                         gravity=gravity)
        program.check(t, state)
        ideal["steering_wheel_angle"][:, k] = sw
        ideal["throttle"][:, k] = throttle
        ideal["engine_speed"][:, k] = s0.engine_speed_rad_s
        ideal["gear"][:, k] = s0.gear
        for j, name in enumerate(WHEEL_SPEED_NAMES):
            ideal[name][:, k] = s0.wheel_speed_rad_s[:, j]
        ideal["ax"][:, k] = out.imu_ax_m_s2
        ideal["ay"][:, k] = out.imu_ay_m_s2
        ideal["yaw_rate"][:, k] = s0.yaw_rate_rad_s
        if k % every == 0:
            i = k // every
            truth["true_vx"][:, i] = s0.vx_m_s
            vy_cog = plant.cog_lateral_velocity(s0)
            truth["true_vy"][:, i] = vy_cog
            truth["true_yaw_rate"][:, i] = s0.yaw_rate_rad_s
            truth["true_sideslip"][:, i] = np.arctan2(vy_cog, s0.vx_m_s)
            truth["true_roll"][:, i] = s0.roll_rad
            truth["mu"][:, i] = mu if road.uniform else mu_now.mean(axis=1)
            for name, val in (
                ("x_m", s0.x_m), ("y_m", s0.y_m), ("yaw_rad", s0.yaw_rad),
                ("ay_m_s2", out.ay_m_s2), ("ay_cog_m_s2", out.ay_cog_m_s2),
                ("ax_m_s2", out.ax_m_s2),
                ("roll_rate_rad_s", s0.roll_rate_rad_s),
                ("engine_speed_rad_s", s0.engine_speed_rad_s), ("gear", s0.gear),
                ("throttle", throttle), ("brake", brake), ("steering_wheel_angle", sw),
                ("wheel_speed_min_rad_s", s0.wheel_speed_rad_s.min(axis=1)),
                ("fz_min_n", out.fz_n.min(axis=1)),
            ):
                diag[name][:, i] = val
        if k % 100 == 0:
            bad = ~state.is_finite()
            if bad.any():
                s = scenarios[int(np.flatnonzero(bad)[0])]
                raise SimulationError(f"non-finite plant state at t = {t:.3f} s in {s}")
    # The last recorded step's "after" state is never needed: records are at t_k.
    return BatchResult(
        scenarios=scenarios,
        t=np.arange(n_out) * every * dt,
        truth=truth,
        diagnostics=diag,
        ideal=ideal,
        t_ideal=np.arange(n_steps + 1) * dt,
        metadata=program.metadata(),
    )


def _n_out(duration_s: float) -> int:
    # Samples at 0, 5 ms, ... up to the record's end, as the sensor model counts them
    # (rounding instead of flooring gave one sample more than the sensors' grid for records
    # whose length is not a multiple of 5 ms, e.g. a 7.459 s lane change).
    return int(math.floor(duration_s * OUTPUT_RATE_HZ + 1e-9)) + 1


def _simulate_chunk(
    scenarios: list[Scenario], vehicle: VehicleParams | list[VehicleParams], spec: SensorSpec,
    dt: float,
) -> tuple[list[dict[str, np.ndarray]], np.ndarray]:
    """Integrate a chunk and measure it; per-run column arrays (each run's own length)."""
    res = simulate_batch(scenarios, vehicle, dt)
    vehicles = [vehicle] * len(scenarios) if isinstance(vehicle, VehicleParams) else vehicle
    per_run: list[dict[str, np.ndarray]] = [{} for _ in scenarios]
    # Sensors are measured per record length (so a run's noise never depends on its batch)
    # and per parameter set (the ESP's speed estimate reads the car's geometry).
    groups: dict[tuple[float, int], list[int]] = {}
    for j, s in enumerate(scenarios):
        groups.setdefault((s.record_duration_s, id(vehicles[j])), []).append(j)
    every = round(1.0 / (OUTPUT_RATE_HZ * dt))
    for (duration, _), js in groups.items():
        n_out = _n_out(duration)
        n_ideal = (n_out - 1) * every + 1
        ideal = {k: v[js, :n_ideal] for k, v in res.ideal.items()}
        t_out, chans = measure(ideal, res.t_ideal[:n_ideal], spec, vehicles[js[0]],
                               [scenarios[j].seed for j in js])
        if len(t_out) != n_out or not np.allclose(t_out, res.t[:n_out], atol=1e-9):
            raise RuntimeError("sensor output grid does not match the truth grid")
        for row, j in enumerate(js):
            cols = {"t": res.t[:n_out]}
            cols.update({k: np.asarray(chans[k][row], dtype=float) for k in SENSOR_NAMES})
            cols.update({k: res.truth[k][j, :n_out] for k in TRUTH_NAMES})
            per_run[j] = cols
    return per_run, res.metadata["cone_hits"]


def _check_memory(scenarios: Sequence[Scenario], tasks: list[tuple[Any, list[int]]],
                  workers: int) -> None:
    """Refuse, before any work, a simulation whose batches and dataset cannot fit in memory."""
    durations = [s.record_duration_s for s in scenarios]
    # The largest batches run at once (one per worker), each as long as its longest record.
    batches = sorted((len(c) * max(durations[i] for i in c) for _, c in tasks), reverse=True)
    need = (BATCH_BYTES_PER_RUN_S * sum(batches[:max(workers, 1)])
            + DATASET_BYTES_PER_RUN_S * sum(durations))
    check_fits(need, f"simulate: {len(scenarios):,} runs, {sum(durations):,.0f} simulated s "
               f"(records up to {max(durations):g} s)",
               "fewer or shorter runs, a smaller max_batch or fewer workers")


def _chunks(idx: list[int], max_batch: int, workers: int) -> list[list[int]]:
    """Split run indices into at most ``max_batch``-sized chunks, at least one per worker."""
    n_chunks = max(-(-len(idx) // max_batch), min(workers, len(idx)))
    size = -(-len(idx) // n_chunks)
    return [idx[i:i + size] for i in range(0, len(idx), size)]


def simulate(
    scenarios: Sequence[Scenario],
    vehicle: VehicleParams | str | Sequence[VehicleParams] = "sedan_d",
    sensors: SensorSpec | str = "default",
    dt: float = DEFAULT_DT_S,
    max_batch: int = MAX_BATCH,
    workers: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> Dataset:
    """Simulate scenarios and return the dataset (sensor streams and truth at 200 Hz).

    Runs are integrated in vectorized batches of any manoeuvres, roads, cars and perturbed
    variants (those :func:`vehicle.batch_params.batch_key` lets share one), split over worker
    processes. The result does not
    depend on the grouping, chunking or number of workers: every run is integrated
    independently of the others in its batch, and its sensor noise depends only on its own
    seed.

    Parameters
    ----------
    scenarios : sequence of Scenario
        Runs; ``run_id`` is the position in this sequence.
    vehicle : VehicleParams, str, or a sequence of VehicleParams
        Plant parameters, or a preset name / TOML path; or one parameter set per scenario
        (e.g. :func:`vehicle.perturb.perturb`'s per-run truth vehicles): runs whose sets
        differ only in per-run parameters (:func:`vehicle.batch_params.batch_key`) are
        batched together.
    sensors : SensorSpec or str
        Sensor specification, or a spec name / TOML path.
    dt : float
        Integration step, s (default 1 ms).
    max_batch : int
        Most runs integrated together (memory bound: about 0.06 MB per simulated second per
        run at 1 kHz, ``benchmarks/bench_memory.py``). A request whose batches and dataset
        cannot fit in the available memory is refused before any work
        (:class:`vehicle.memory.MemoryRefusal`).
    workers : int, optional
        Worker processes; default the number of CPU cores (at most 8); 1 runs in-process.
    progress : callable, optional
        Called with the number of runs just finished.
    """
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("scenarios: expected at least one scenario")
    if isinstance(vehicle, list | tuple):
        if len(vehicle) != len(scenarios):
            raise ValueError(f"vehicle: expected one VehicleParams per scenario "
                             f"({len(scenarios)}), got {len(vehicle)}")
        if not all(isinstance(v, VehicleParams) for v in vehicle):
            raise TypeError("vehicle: a sequence must hold VehicleParams only")
        per_run = list(vehicle)
    else:
        per_run = [load_vehicle(vehicle) if isinstance(vehicle, str) else vehicle]
    vehicles: list[VehicleParams] = []  # distinct parameter sets, first-seen order
    index: dict[VehicleParams, int] = {}
    for v in per_run:
        index.setdefault(v, len(index))
        if len(vehicles) < len(index):
            vehicles.append(v)
    vehicle_of = [index[v] for v in per_run] if len(per_run) > 1 else [0] * len(scenarios)
    # Parameter sets that may share a batch (perturbed variants of one car).
    kinds: dict[tuple, int] = {}
    kind_of = [kinds.setdefault(batch_key(v), len(kinds)) for v in vehicles]
    spec = load_sensor_spec(sensors) if isinstance(sensors, str) else sensors
    if workers is None:
        workers = min(os.cpu_count() or 1, 8)
    if workers < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    if mp.current_process().daemon:  # e.g. inside a Dask or pool worker: no grandchildren
        workers = 1
    # One batch holds every run whose parameters may share one (the cars of the fleet and
    # their perturbed variants), whatever their manoeuvre and road: a step costs about as
    # much for one run as for a hundred.
    groups: dict[int, list[int]] = {}
    for i in range(len(scenarios)):
        groups.setdefault(kind_of[vehicle_of[i]], []).append(i)
    # Longest records first so the slowest chunks start early.
    for idx in groups.values():
        idx.sort(key=lambda i: -scenarios[i].record_duration_s)

    def batch_vehicle(chunk: list[int]) -> VehicleParams | list[VehicleParams]:
        sets = {vehicle_of[i] for i in chunk}
        if len(sets) == 1:
            return vehicles[sets.pop()]
        return [vehicles[vehicle_of[i]] for i in chunk]

    tasks = [(batch_vehicle(c), c) for idx in groups.values()
             for c in _chunks(idx, max_batch, workers)]
    _check_memory(scenarios, tasks, workers)
    columns: dict[int, dict[str, np.ndarray]] = {}
    cone_hits = np.full(len(scenarios), -1)

    def collect(chunk: list[int], result) -> None:
        per_run, hits = result
        for j, run_id in enumerate(chunk):
            columns[run_id] = per_run[j]
            cone_hits[run_id] = hits[j]
        if progress is not None:
            progress(len(chunk))

    if workers == 1 or len(tasks) == 1:
        for v, chunk in tasks:
            collect(chunk, _simulate_chunk([scenarios[i] for i in chunk], v, spec, dt))
    else:
        # fork where the platform has it: a user's script then needs no ``__main__`` guard, and
        # the workers run numpy only; elsewhere spawn.
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("fork" if "fork" in methods else "spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx) as ex:
            futures = {ex.submit(_simulate_chunk, [scenarios[i] for i in chunk], v, spec, dt):
                       chunk for v, chunk in tasks}
            for fut in as_completed(futures):
                collect(futures[fut], fut.result())
    rows = [s.as_row() for s in scenarios]
    if not all(s.road.is_default for s in scenarios):  # every run gets the road columns
        rows = [dict(r, **s.road.as_row(full=True)) for r, s in zip(rows, scenarios, strict=True)]
    runs = pd.DataFrame(rows)
    runs.insert(0, "run_id", np.arange(len(scenarios), dtype=np.int64))
    runs["cone_hits"] = cone_hits
    n_rows = [len(columns[i]["t"]) for i in range(len(scenarios))]
    data = {"run_id": np.repeat(np.arange(len(scenarios), dtype=np.int64), n_rows)}
    for name in ("t", *SENSOR_NAMES, *TRUTH_NAMES):
        data[name] = np.concatenate([columns[i][name] for i in range(len(scenarios))])
    samples = pd.DataFrame(data)

    # Per-run truth vehicles (perturbations) keep their nominal car's name.
    names = ",".join(dict.fromkeys(v.name for v in vehicles))
    attrs = {"vehicle": names, "sensors": getattr(spec, "name", str(sensors)),
             "dt_s": dt, "version": __version__}
    return Dataset(runs=runs, samples=samples, attrs=attrs)
