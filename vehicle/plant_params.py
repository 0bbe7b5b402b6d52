"""What the plant reads from one vehicle parameter set, derived once per set.

:class:`vehicle.plant.Plant` stacks these over the runs of a batch (:mod:`vehicle.batch_params`):
a value every run shares stays a float (or a per-wheel array), one that differs becomes an
array over the runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vehicle.params import VehicleParams

__all__ = ["COLUMNS", "run_properties"]

#: Per-run scalars that act on per-wheel arrays: stacked as columns (n, 1).
COLUMNS = ("wheel_radius_col_m", "rolling_resistance_col", "max_brake_torque_col_nm",
            "relax_long_m", "relax_lat_m")


def run_properties(p: VehicleParams, one_tyre: bool) -> dict[str, Any]:
    """Everything :meth:`vehicle.plant.Plant.step` reads from one parameter set.

    Parameters
    ----------
    p : VehicleParams
    one_tyre : bool
        Every car of the batch has the same tyre on both axles: relaxation lengths are one
        number (m) per run, else one per wheel.

    Returns
    -------
    dict
        Name -> float [SI units, named in the key] or per-wheel / per-axle ndarray; the
        mass-matrix inverse as its four entries; wheel indices of the driven and free wheels.
    """
    a, b = p.cog_to_front_axle_m, p.cog_to_rear_axle_m
    m, ms = p.mass_kg, p.sprung_mass_kg
    L = p.wheelbase_m
    h_roll_arm = p.cog_height_m - p.roll_axis_height_at_cog_m
    # Lateral/roll coupling: [m, -ms h; -ms h, I_roll_axis] [dvy, droll_rate] = rhs.
    mass_matrix = np.array([[m, -ms * h_roll_arm], [-ms * h_roll_arm, p.roll_inertia_kgm2]])
    inv = np.linalg.inv(mass_matrix)
    # Per-axle share of the sprung and unsprung mass for the lateral load transfer.
    ms_front, ms_rear = ms * b / L, ms * a / L
    mu_axle = 2 * p.unsprung_mass_per_wheel_kg
    front = np.array([True, True, False, False])
    driven = front if p.powertrain.driven_axle == "front" else ~front
    tf, tr = p.tyre_front, p.tyre_rear
    if one_tyre:
        relax_long: float | np.ndarray = tf.relaxation_length_longitudinal_m
        relax_lat: float | np.ndarray = tf.relaxation_length_lateral_m
    else:
        relax_long = np.array([tf.relaxation_length_longitudinal_m] * 2
                              + [tr.relaxation_length_longitudinal_m] * 2)
        relax_lat = np.array([tf.relaxation_length_lateral_m] * 2
                             + [tr.relaxation_length_lateral_m] * 2)
    return {
        "mass_kg": m, "sprung_mass_kg": ms, "yaw_inertia_kgm2": p.yaw_inertia_kgm2,
        "roll_inertia_kgm2": p.roll_inertia_kgm2, "wheelbase_m": L,
        "cog_height_m": p.cog_height_m, "track_front_m": p.track_front_m,
        "steering_ratio": p.steering_ratio,
        "h_roll_arm": h_roll_arm, "cog_roll_lever_m": ms / m * h_roll_arm,
        # (0.5 rho cd A, multiplied in this order, as the single-car plant always did.)
        "drag_area_factor": 0.5 * p.air_density_kg_m3 * p.drag_coefficient * p.frontal_area_m2,
        "wheel_radius_m": p.wheel_radius_m, "wheel_radius_col_m": p.wheel_radius_m,
        "rolling_resistance_col": p.rolling_resistance_coefficient,
        "max_brake_torque_col_nm": p.brakes.max_brake_torque_nm,
        "engine_inertia_kgm2": p.powertrain.engine_inertia_kgm2,
        "driveline_efficiency": p.powertrain.driveline_efficiency,
        "relax_long_m": relax_long, "relax_lat_m": relax_lat,
        "wheel_x": np.array([a, a, -b, -b]),
        "wheel_y": np.array([p.track_front_m, -p.track_front_m,
                             p.track_rear_m, -p.track_rear_m]) / 2,
        "fz_static": np.array(p.static_axle_load_n).repeat(2) / 2,
        "lat_geom": np.array([
            ms_front * p.roll_centre_height_front_m + mu_axle * p.wheel_radius_m,
            ms_rear * p.roll_centre_height_rear_m + mu_axle * p.wheel_radius_m,
        ]),
        "k_roll": np.array([p.roll_stiffness_front_nm_rad, p.roll_stiffness_rear_nm_rad]),
        "c_roll": np.array([p.roll_damping_front_nms_rad, p.roll_damping_rear_nms_rad]),
        "track": np.array([p.track_front_m, p.track_rear_m]),
        "wheel_inertia": np.where(
            driven, p.wheel_inertia_kgm2 + p.powertrain.driveline_inertia_kgm2 / 2,
            p.wheel_inertia_kgm2),
        "brake_share": np.array([p.brakes.front_fraction] * 2
                                + [1 - p.brakes.front_fraction] * 2) / 2,
        "driven_share": driven / driven.sum(),
        "driven_idx": np.flatnonzero(driven), "free_idx": np.flatnonzero(~driven),
        "mass_matrix_inv": (inv[0, 0], inv[0, 1], inv[1, 0], inv[1, 1]),
    }
