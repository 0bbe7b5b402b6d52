"""Which vehicle parameters may differ between the runs of one plant batch.

The plant (:class:`vehicle.plant.Plant`) integrates a batch of runs with one set of array
operations per step; what a step costs hardly depends on how many runs it holds (about
0.36 ms per step for 1 run, 1.2 ms for 512 on the 2-core reference machine), so a campaign is
only cheap if its records share batches. Its records differ in their truth vehicle by the
perturbations of :mod:`vehicle.perturb` (payload and its position, tyre stiffness, tyre wear):
those parameters are therefore taken per run, as arrays over the batch, and everything else
(geometry, powertrain, brakes, the tyre's shape coefficients) is shared by the batch.

Two parameter sets may share a batch when :func:`batch_key` gives the same key for both.
Arithmetic is the same element by element whether a parameter is a shared float or one entry
of a per-run array, so a run's record does not depend on the batch it was integrated in
(tests/vehicle/test_batch_params.py checks this bit for bit).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from vehicle.params import TyreParams, VehicleParams

__all__ = ["PER_RUN_TYRE_FIELDS", "PER_RUN_VEHICLE_FIELDS", "batch_key", "check_batch",
           "derive", "per_run"]

#: Vehicle fields that may differ within a batch (what :func:`vehicle.perturb.perturb` changes
#: besides the tyres); ``name`` is ignored.
PER_RUN_VEHICLE_FIELDS = ("mass_kg", "sprung_mass_kg", "yaw_inertia_kgm2", "roll_inertia_kgm2",
                          "cog_to_front_axle_m", "cog_to_rear_axle_m")
#: Tyre fields that may differ within a batch: the cornering-stiffness factor and the peak
#: friction coefficients (the tyre law uses them in arithmetic only, never in a branch or in
#: its cached combined-slip polynomials).
PER_RUN_TYRE_FIELDS = ("pky1", "pdx1", "pdx2", "pdy1", "pdy2")


def _tyre_key(t: TyreParams) -> tuple[Any, ...]:
    return tuple(getattr(t, f.name) for f in dataclasses.fields(t)
                 if f.name not in PER_RUN_TYRE_FIELDS)


def batch_key(vehicle: VehicleParams) -> tuple[Any, ...]:
    """Hashable key: parameter sets with equal keys can share one plant batch.

    Parameters
    ----------
    vehicle : VehicleParams

    Returns
    -------
    tuple
        Every field but ``name`` and :data:`PER_RUN_VEHICLE_FIELDS`, the tyres without
        :data:`PER_RUN_TYRE_FIELDS`.
    """
    key: list[Any] = []
    for f in dataclasses.fields(vehicle):
        if f.name == "name" or f.name in PER_RUN_VEHICLE_FIELDS:
            continue
        v = getattr(vehicle, f.name)
        key.append((f.name, _tyre_key(v) if isinstance(v, TyreParams) else v))
    return tuple(key)


def check_batch(vehicles: Sequence[VehicleParams]) -> None:
    """Raise ValueError naming the first shared parameter that differs within ``vehicles``."""
    first = vehicles[0]
    ref = batch_key(first)
    for i, v in enumerate(vehicles):
        key = batch_key(v)
        if key == ref:
            continue
        for (name, a), (_, b) in zip(ref, key, strict=True):
            if a != b:
                raise ValueError(
                    f"vehicle[{i}].{name}: runs of one batch must share it (only "
                    f"{', '.join(PER_RUN_VEHICLE_FIELDS)} and the tyres' "
                    f"{', '.join(PER_RUN_TYRE_FIELDS)} may differ per run); got {b!r}, "
                    f"vehicle[0] has {a!r}")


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


def derive(vehicles: Sequence[VehicleParams], fn: Callable[[VehicleParams], Any],
           column: bool = False) -> Any:
    """:func:`per_run` of ``fn(vehicle)`` over the runs (each distinct parameter set once)."""
    cache: dict[int, Any] = {}
    values = []
    for v in vehicles:
        if id(v) not in cache:
            cache[id(v)] = fn(v)
        values.append(cache[id(v)])
    return per_run(values, column)
