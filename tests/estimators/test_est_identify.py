"""Identification of the single-track parameters from records (estimators.identify)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from estimators.identify import IdentificationError, identify_single_track
from estimators.params import load_single_track

#: Shipped identified axle stiffness against the oracle's, relative (the README states it;
#: ``tests/test_readme_numbers.py`` checks that).
SHIPPED_STIFFNESS_REL = 0.15


def _steady_records(p, speeds, wheel_angles_rad, mu=1.0, dt=0.005, duration_s=2.0):
    """Steady cornering of the model's own axle law, solved exactly (no dynamics).

    For a steady turn at (vx, r): ay = r vx; the axle forces follow from the force and moment
    balance; the slip angles from inverting the axle law; vy and delta from the slip angles.
    """
    a, b, m = p.cog_to_front_axle_m, p.cog_to_rear_axle_m, p.mass_kg
    fz_f, fz_r = p.static_axle_load_n
    c = p.tyre_shape

    def inverse(force, k, fz):
        d = mu * p.peak_friction * fz
        bb = k / (c * d)
        return np.tan(np.arcsin(force / d) / c) / bb

    records = []
    n = int(duration_s / dt)
    for vx in speeds:
        for ay in wheel_angles_rad:  # reused as the steady lateral accelerations [m/s^2]
            ff = b * m * ay / (a + b)
            fr = a * m * ay / (a + b)
            ar = inverse(fr, p.cornering_stiffness_rear_n_rad, fz_r)
            r = ay / vx
            vy = np.tan(-ar) * vx + b * r
            af_plus = inverse(ff, p.cornering_stiffness_front_n_rad, fz_f)
            # small-angle front: F_f cos(delta) ~ F_f; one fixed-point pass for cos(delta)
            delta = af_plus + np.arctan2(vy + a * r, vx)
            ff2 = ff / np.cos(delta)
            delta = inverse(ff2, p.cornering_stiffness_front_n_rad, fz_f) + np.arctan2(
                vy + a * r, vx)
            records.append(pd.DataFrame({
                "t": np.arange(n) * dt,
                "steering_wheel_angle": np.full(n, delta * p.steering_ratio),
                "true_vx": np.full(n, vx), "true_vy": np.full(n, vy),
                "true_yaw_rate": np.full(n, r)}))
    return records


def test_recovers_the_model_that_made_the_records():
    truth = load_single_track("sedan_d_oracle").with_(
        cornering_stiffness_front_n_rad=70e3, cornering_stiffness_rear_n_rad=120e3,
        peak_friction=0.95, tyre_shape=1.4)
    records = _steady_records(truth, speeds=(10.0, 20.0, 30.0),
                              wheel_angles_rad=np.linspace(-8.5, 8.5, 25))
    guess = truth.with_(cornering_stiffness_front_n_rad=50e3,
                        cornering_stiffness_rear_n_rad=50e3, peak_friction=1.0, tyre_shape=1.3)
    res = identify_single_track(records, guess)
    p = res.params
    assert p.cornering_stiffness_front_n_rad == pytest.approx(70e3, rel=0.02)
    assert p.cornering_stiffness_rear_n_rad == pytest.approx(120e3, rel=0.02)
    # Below the peak, peak friction and shape trade off against each other (both bend the
    # curve): what the records determine is the curve itself over the slip range they cover.
    fz = truth.static_axle_load_n[1]

    def axle_law(q, alpha):
        d = q.peak_friction * fz
        k = q.cornering_stiffness_rear_n_rad
        return d * np.sin(q.tyre_shape * np.arctan(k / (q.tyre_shape * d) * alpha))

    alpha = np.linspace(0.0, 0.06, 13)  # the records' rear slip range
    np.testing.assert_allclose(axle_law(p, alpha), axle_law(truth, alpha),
                               atol=0.02 * truth.peak_friction * fz)
    assert res.rms_ay_residual_m_s2 < 0.05
    # what is measured is kept
    assert p.mass_kg == truth.mass_kg and p.yaw_inertia_kgm2 == truth.yaw_inertia_kgm2


def test_plant_jturns_give_the_plant_axle_stiffness_within_15_percent():
    """J-turns of the truth plant (transient tyres, roll, load transfer) against the oracle."""
    from study.identify import identify_dataset, measured_base
    from vehicle.grids import jturn_grid
    from vehicle.params import load_vehicle
    from vehicle.simulate import simulate

    scen = jturn_grid(angles_deg=(30.0, 90.0), speeds_kmh=(40.0, 80.0), mus=(1.0,),
                      directions=("left",))
    ds = simulate(scen, vehicle="sedan_d", workers=1)
    oracle = load_single_track("sedan_d_oracle")
    res, p = identify_dataset(ds, measured_base(load_vehicle("sedan_d")), "test")
    assert p.cornering_stiffness_front_n_rad == pytest.approx(
        oracle.cornering_stiffness_front_n_rad, rel=0.15)
    assert p.cornering_stiffness_rear_n_rad == pytest.approx(
        oracle.cornering_stiffness_rear_n_rad, rel=0.15)
    assert 0.7 < p.peak_friction < 1.2


def test_no_excitation_is_an_error():
    p = load_single_track("sedan_d_oracle")
    rec = pd.DataFrame({"t": np.arange(400) * 0.005, "steering_wheel_angle": 0.0,
                        "true_vx": 20.0, "true_vy": 0.0, "true_yaw_rate": 0.0})
    with pytest.raises(IdentificationError, match="excitation"):
        identify_single_track([rec], p)


def test_missing_reference_column_is_named():
    p = load_single_track("sedan_d_oracle")
    rec = pd.DataFrame({"t": np.arange(400) * 0.005, "steering_wheel_angle": 0.0,
                        "true_vx": 20.0})
    with pytest.raises(IdentificationError, match="true_vy"):
        identify_single_track([rec], p)


@pytest.mark.parametrize("name", ["sedan_d", "suv", "hatchback", "city_car", "sports_rwd",
                                  "bmw_320i"])
def test_shipped_fleet_files_are_identified_and_close_to_the_oracle(name):
    """Each car's estimator file was identified from its own J-turn grid, not copied."""
    ident, oracle = load_single_track(name), load_single_track(f"{name}_oracle")
    assert ident.source.startswith("identified from grid 'train'")
    assert oracle.source.startswith("oracle:")
    for field in ("cornering_stiffness_front_n_rad", "cornering_stiffness_rear_n_rad"):
        assert getattr(ident, field) == pytest.approx(getattr(oracle, field),
                                                      rel=SHIPPED_STIFFNESS_REL)
        assert getattr(ident, field) != getattr(oracle, field)


def test_a_spinning_car_is_not_read_as_a_soft_tyre():
    """Large slip at small ay (a spin) must not enter the linear range."""
    p = load_single_track("sedan_d_oracle")
    good = _steady_records(p, speeds=(15.0, 25.0), wheel_angles_rad=np.linspace(-6, 6, 13))
    n = 400
    spin = pd.DataFrame({"t": np.arange(n) * 0.005, "steering_wheel_angle": 0.0,
                         "true_vx": 10.0, "true_vy": 6.0, "true_yaw_rate": 0.0})
    res = identify_single_track([*good, spin], p)
    assert res.params.cornering_stiffness_front_n_rad == pytest.approx(
        p.cornering_stiffness_front_n_rad, rel=0.05)


def test_the_shipped_file_is_re_identified_from_a_reduced_grid():
    """Issue 23: the shipped identified file was never re-identified. Every 22nd run of the
    J-turn training grid it was identified from (20 of 440; ``python -m study.identify
    --vehicle sedan_d --write`` uses all) gives the shipped axle stiffnesses and peak friction
    within 2 % and the shape within 10 %. Measured (2026-12-20): stiffness -0.22 % / -0.45 %,
    peak +0.18 %, shape +6.2 % (every 11th run: -0.50 / -0.25 / -0.93 / +0.48 %)."""
    from study.identify import identify_dataset, measured_base
    from vehicle.grids import grid
    from vehicle.params import load_vehicle
    from vehicle.simulate import simulate

    ds = simulate(grid("train")[::22], vehicle="sedan_d", workers=2)
    _, p = identify_dataset(ds, measured_base(load_vehicle("sedan_d")), "test")
    shipped = load_single_track("sedan_d")
    for key, rel in (("cornering_stiffness_front_n_rad", 0.02),
                     ("cornering_stiffness_rear_n_rad", 0.02), ("peak_friction", 0.02),
                     ("tyre_shape", 0.10)):
        assert getattr(p, key) == pytest.approx(getattr(shipped, key), rel=rel), key
    assert "identified from" in shipped.source
