"""Which vehicle parameters may differ between the runs of one plant batch.

The plant (:class:`vehicle.plant.Plant`) integrates a batch of runs with one set of array
operations per step; what a step costs hardly depends on how many runs it holds (about
0.3 ms per step for 1 run, 1.7 ms for 512 on the 2-core reference machine,
``benchmarks/bench_batch.py``), so a campaign is only cheap if its records share batches:
the cars of the fleet and their perturbed variants (:mod:`vehicle.perturb`). The plant
therefore takes almost every parameter per run, as an array over the batch: masses,
inertias and geometry, resistances, brakes, the tyres' load, stiffness, grip and relaxation,
the engine map's values, final drive, inertias and driven axle. What a batch shares
(:func:`batch_key`) is what decides the code path or a table's layout: the Ackermann
fraction, the tyres' shape coefficients (their branches and cached combined-slip
polynomials), the engine map's breakpoints, the gearbox, converter and shift schedule.

Two parameter sets may share a batch when :func:`batch_key` gives the same key for both (all
presets of ``vehicle/data/presets`` do). Arithmetic is the same element by element whether a
parameter is a shared float or one entry of a per-run array, so a run's record does not
depend on the batch it was integrated in (tests/vehicle/test_batch_params.py checks this bit
for bit).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from vehicle.params import VehicleParams

__all__ = ["PER_RUN_POWERTRAIN_FIELDS", "PER_RUN_TYRE_FIELDS", "SHARED_VEHICLE_FIELDS",
           "batch_key", "check_batch", "distinct", "per_run",
           "per_run_vehicles"]

#: Vehicle fields that must be equal within a batch (every other float field, and ``name``,
#: may differ).
SHARED_VEHICLE_FIELDS = ("ackermann_fraction",)
#: Tyre fields that may differ within a batch: they enter the tyre law in arithmetic only,
#: never in a branch or in its cached combined-slip polynomials.
PER_RUN_TYRE_FIELDS = ("fnomin_n", "unloaded_radius_m", "relaxation_length_lateral_m",
                       "relaxation_length_longitudinal_m", "pky1", "pky2", "pdx1", "pdx2",
                       "pdy1", "pdy2")
#: Powertrain fields that may differ within a batch (:class:`vehicle.powertrain.PowertrainBatch`).
PER_RUN_POWERTRAIN_FIELDS = ("engine_torque_map_nm", "engine_inertia_kgm2", "final_drive_ratio",
                             "driveline_inertia_kgm2", "driven_axle")


def _without(obj: Any, per_run_fields: Sequence[str]) -> tuple[Any, ...]:
    return tuple(getattr(obj, f.name) for f in dataclasses.fields(obj)
                 if f.name not in per_run_fields)


def batch_key(vehicle: VehicleParams) -> tuple[Any, ...]:
    """Hashable key: parameter sets with equal keys can share one plant batch.

    Parameters
    ----------
    vehicle : VehicleParams

    Returns
    -------
    tuple
        ``(name, value)`` of what a batch shares: :data:`SHARED_VEHICLE_FIELDS`, the tyres
        without :data:`PER_RUN_TYRE_FIELDS`, the powertrain without
        :data:`PER_RUN_POWERTRAIN_FIELDS`.
    """
    key: list[Any] = [(name, getattr(vehicle, name)) for name in SHARED_VEHICLE_FIELDS]
    key.append(("tyre_front", _without(vehicle.tyre_front, PER_RUN_TYRE_FIELDS)))
    key.append(("tyre_rear", _without(vehicle.tyre_rear, PER_RUN_TYRE_FIELDS)))
    key.append(("powertrain", _without(vehicle.powertrain, PER_RUN_POWERTRAIN_FIELDS)))
    return tuple(key)


def per_run_vehicles(vehicle: VehicleParams | Sequence[VehicleParams], n: int
                     ) -> list[VehicleParams]:
    """One parameter set per run: ``vehicle`` repeated ``n`` times, or the sequence checked
    to hold ``n`` sets (a ValueError names the counts)."""
    vehicles = [vehicle] * n if isinstance(vehicle, VehicleParams) else list(vehicle)
    if len(vehicles) != n:
        raise ValueError(f"vehicle: expected one VehicleParams per run ({n}), got "
                         f"{len(vehicles)}")
    return vehicles


def distinct(values: Sequence[Any]) -> tuple[list[Any], np.ndarray]:
    """The distinct objects of a per-run sequence (by identity, first-seen order) and the
    index of each run's in that list (intp array (n,))."""
    index: dict[int, int] = {}
    unique: list[Any] = []
    for v in values:
        if id(v) not in index:
            index[id(v)] = len(unique)
            unique.append(v)
    return unique, np.array([index[id(v)] for v in values], dtype=np.intp)


def check_batch(vehicles: Sequence[VehicleParams]) -> None:
    """Raise ValueError naming the first shared parameter that differs within ``vehicles``."""
    unique, row = distinct(vehicles)
    keys = [batch_key(v) for v in unique]
    ref = keys[0]
    for i, j in enumerate(row.tolist()):
        key = keys[j]
        if key == ref:
            continue
        for (name, a), (_, b) in zip(ref, key, strict=True):
            if a != b:
                raise ValueError(
                    f"vehicle[{i}].{name}: runs of one batch must share it (see "
                    f"vehicle.batch_params.batch_key); got {b!r}, vehicle[0] has {a!r}")


def per_run(values: Sequence[Any], column: bool = False) -> Any:
    """One value per run, collapsed to the shared value when all runs have the same.

    Parameters
    ----------
    values : sequence of float or ndarray
        One value per run (each of the same shape).
    column : bool
        Stack scalars as a column ``(n, 1)`` (to broadcast against per-wheel arrays) instead
        of ``(n,)``.

    Returns
    -------
    float, ndarray
        ``values[0]`` when every value equals it (the batch then computes exactly as a
        single-vehicle one), else the stacked array ``(n, ...)``.
    """
    first = values[0]
    if all(np.array_equal(v, first) for v in values[1:]):
        return first
    out = np.stack([np.asarray(v, dtype=float) for v in values])
    return out[:, None] if column and out.ndim == 1 else out
