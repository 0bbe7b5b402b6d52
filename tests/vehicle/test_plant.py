"""The truth plant tested as physics: analytic linear range, friction bounds, signs, robustness."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vehicle.manoeuvres import RUN_IN_S, Scenario
from vehicle.params import GRAVITY_M_S2, load_vehicle, roll_gradient_rad_per_m_s2
from vehicle.plant import Plant
from vehicle.simulate import simulate_batch
from vehicle.tyre import tyre_forces

VP = load_vehicle("sedan_d")
LINEAR_SPEEDS_KMH = (40.0, 70.0, 100.0)
LINEAR_AY_M_S2 = 0.5


def axle_cornering_stiffness(vp, fz_wheel: float) -> float:
    """The plant's own axle cornering stiffness (N/rad): slope of a mirrored tyre pair."""
    a = 1e-4
    fy = [
        sum(tyre_forces(0.0, s * a, fz_wheel, 1.0, vp.tyre, side)[1] for side in (-1.0, 1.0))
        for s in (1.0, -1.0)
    ]
    return -(fy[0] - fy[1]) / (2 * a)


def linear_bicycle(vp, v: float) -> dict[str, float]:
    """Steady-state linear single-track model from the plant's parameters."""
    fzf, fzr = (f / 2 for f in vp.static_axle_load_n)
    cf, cr = axle_cornering_stiffness(vp, fzf), axle_cornering_stiffness(vp, fzr)
    a, b, L, m = vp.cog_to_front_axle_m, vp.cog_to_rear_axle_m, vp.wheelbase_m, vp.mass_kg
    k_us = m / L * (b / cf - a / cr)  # understeer gradient, rad per m/s^2
    r_gain = v / (L + k_us * v**2)  # yaw rate per road-wheel angle, 1/s
    vy_per_r = b - m * a * v**2 / (cr * L)  # lateral velocity per yaw rate, m
    return {"k_us": k_us, "r_gain": r_gain, "vy_per_r": vy_per_r, "cf": cf, "cr": cr}


@pytest.fixture(scope="module")
def linear_runs():
    scen = []
    for v_kmh in LINEAR_SPEEDS_KMH:
        v = v_kmh / 3.6
        lin = linear_bicycle(VP, v)
        delta = LINEAR_AY_M_S2 / (v * lin["r_gain"])
        scen.append(Scenario(manoeuvre="jturn", speed_kmh=v_kmh, mu=1.0,
                             steering_wheel_angle_deg=float(np.degrees(delta * VP.steering_ratio)),
                             steering_rate_deg_s=100.0, duration_s=8.0))
    return simulate_batch(scen, VP)


@pytest.fixture(scope="module")
def limit_runs():
    """Saturating J-turns (120 deg) on three frictions, mirror pairs, a spin-out candidate."""
    scen = [
        Scenario(manoeuvre="jturn", speed_kmh=80, mu=0.3, steering_wheel_angle_deg=120),
        Scenario(manoeuvre="jturn", speed_kmh=80, mu=0.5, steering_wheel_angle_deg=120),
        Scenario(manoeuvre="jturn", speed_kmh=80, mu=1.0, steering_wheel_angle_deg=120),
        Scenario(manoeuvre="jturn", speed_kmh=120, mu=0.3, steering_wheel_angle_deg=120),
        Scenario(manoeuvre="jturn", speed_kmh=60, mu=1.0, steering_wheel_angle_deg=60),
        Scenario(manoeuvre="jturn", speed_kmh=60, mu=1.0, steering_wheel_angle_deg=60,
                 direction="right"),
        Scenario(manoeuvre="jturn", speed_kmh=20, mu=0.3, steering_wheel_angle_deg=40),
        Scenario(manoeuvre="jturn", speed_kmh=80, mu=0.3, steering_wheel_angle_deg=60),
        Scenario(manoeuvre="sine", speed_kmh=100, mu=0.3, steering_wheel_angle_deg=120,
                 frequency_hz=0.5),
    ]
    scen = [dataclasses.replace(s, duration_s=9.0) for s in scen]
    return simulate_batch(scen, VP)


def _hold(res, t_from: float) -> slice:
    return slice(int(round(t_from * 200)), None)


def test_linear_yaw_rate_gain_matches_bicycle_model(linear_runs):
    """Steady-state yaw-rate gain within 5 % of the analytic linear single-track model.

    The model uses the plant's own axle cornering stiffness (slope of a mirrored pair of its
    tyres at the static wheel load) and its understeer gradient. Measured here: -0.5 %, -1.4 %
    and -2.7 % at 40, 70 and 100 km/h; the deficit grows with the drive force that the front
    tyres carry against the drag (combined slip lowers their cornering stiffness).
    """
    res = linear_runs
    hold = _hold(res, 6.0)
    for i, s in enumerate(res.scenarios):
        v = s.speed_m_s
        delta = np.radians(s.steering_wheel_angle_deg) / VP.steering_ratio
        lin = linear_bicycle(VP, v)
        r_ss = res.truth["true_yaw_rate"][i, hold].mean()
        assert r_ss / delta == pytest.approx(lin["r_gain"], rel=0.05), s.speed_kmh
        # The understeer gradient makes the gain fall below the neutral-steer v / L.
        assert r_ss / delta < v / VP.wheelbase_m


def test_linear_lateral_velocity_matches_bicycle_model(linear_runs):
    """vy / r = b - m a v^2 / (C_r L): sign change with speed (kinematic -> dynamic sideslip)."""
    res = linear_runs
    hold = _hold(res, 6.0)
    for i, s in enumerate(res.scenarios):
        lin = linear_bicycle(VP, s.speed_m_s)
        r_ss = res.truth["true_yaw_rate"][i, hold].mean()
        vy_ss = res.truth["true_vy"][i, hold].mean()
        # vy/r = b - m a v^2/(Cr L) is a difference of two terms (zero near 51 km/h here), so
        # the 5 % tolerance applies to the terms' magnitudes, not to their small difference.
        scale = VP.cog_to_rear_axle_m + abs(lin["vy_per_r"] - VP.cog_to_rear_axle_m)
        assert vy_ss / r_ss == pytest.approx(lin["vy_per_r"], abs=0.05 * scale)
    assert lin["vy_per_r"] < 0 < linear_bicycle(VP, 40 / 3.6)["vy_per_r"]


def test_roll_gradient_matches_analytic(linear_runs):
    res = linear_runs
    hold = _hold(res, 6.0)
    for i in range(len(res.scenarios)):
        ay = res.diagnostics["ay_m_s2"][i, hold].mean()
        roll = res.truth["true_roll"][i, hold].mean()
        assert roll / ay == pytest.approx(roll_gradient_rad_per_m_s2(VP), rel=0.05)
        # Sign convention: a left turn (ay > 0) rolls the body right side down (roll > 0), and
        # the body IMU then reads more than the kinematic ay by g sin(roll).
        assert roll > 0 and ay > 0
        imu = res.ideal["ay"][i, 6000:].mean()
        assert imu - ay == pytest.approx(GRAVITY_M_S2 * np.sin(roll), rel=0.05)


def test_manoeuvre_starts_in_steady_state(linear_runs, limit_runs):
    for res in (linear_runs, limit_runs):
        k = int(RUN_IN_S * 200)
        for i, s in enumerate(res.scenarios):
            vx = res.truth["true_vx"][i, k - 100:k]
            assert abs(vx.mean() - s.speed_m_s) < 0.02 * s.speed_m_s + 0.1, s
            assert abs(np.diff(vx).mean() * 200) < 0.1, s  # |dvx/dt| in m/s^2
            assert np.abs(res.truth["true_yaw_rate"][i, :k]).max() < 1e-3, s


def test_lateral_acceleration_bounded_by_friction(limit_runs):
    """|ay| <= mu g times the tyre's peak friction coefficient, with a 5 % margin.

    The published tyre's peak lateral coefficient is 0.99 at its nominal load and rises to about
    1.05 on the unloaded inner wheels (PDY2 load sensitivity), so mu g alone can be exceeded by a
    few per cent; the bound uses 1.05 mu g, and no run may go beyond it.
    """
    res = limit_runs
    for i, s in enumerate(res.scenarios):
        ay = res.diagnostics["ay_m_s2"][i]
        assert np.abs(ay).max() <= 1.05 * s.mu * GRAVITY_M_S2, s


def test_jturn_saturates_tyres_on_low_friction(limit_runs):
    """120 deg J-turn at 80 km/h on mu = 0.3 saturates the tyres.

    ay is at the friction limit already at 60 deg, doubling the steering to 120 deg gives no
    more (the front axle is past its peak slip angle: ay even falls), and the yaw rate is far
    below the linear model's. Measured: |ay| 2.71 m/s^2 at 60 deg, 2.49 at 120 deg.
    """
    res = limit_runs
    i120, i60 = 0, 7
    s = res.scenarios[i120]
    hold = _hold(res, 5.0)
    ay120 = np.abs(res.diagnostics["ay_m_s2"][i120, hold]).mean()
    ay60 = np.abs(res.diagnostics["ay_m_s2"][i60, hold]).mean()
    assert ay60 > 0.85 * s.mu * GRAVITY_M_S2
    assert ay120 < 1.02 * ay60
    delta = np.radians(s.steering_wheel_angle_deg) / VP.steering_ratio
    r_linear = linear_bicycle(VP, s.speed_m_s)["r_gain"] * delta
    assert np.abs(res.truth["true_yaw_rate"][i120, hold]).mean() < 0.5 * r_linear


def test_spin_out_stays_finite(limit_runs):
    """Sine steer at 100 km/h on mu = 0.3 slides the car far past linear sideslip (measured
    17 deg); in every saturating run of the batch (including 120 km/h, 120 deg on mu = 0.3)
    every state stays finite, no wheel reverses and no load goes below zero."""
    res = limit_runs
    i = 8
    assert np.abs(np.degrees(res.truth["true_sideslip"][i])).max() > 10.0
    for name, arr in res.truth.items():
        assert np.isfinite(arr).all(), name
    for name, arr in res.diagnostics.items():
        assert np.isfinite(arr).all(), name
    assert res.diagnostics["wheel_speed_min_rad_s"].min() >= 0.0
    assert res.diagnostics["fz_min_n"].min() >= 0.0


def test_left_right_mirror_symmetry(limit_runs):
    res = limit_runs
    left, right = 4, 5
    for name in ("true_yaw_rate", "true_vy", "true_roll"):
        np.testing.assert_allclose(res.truth[name][left], -res.truth[name][right],
                                   rtol=1e-6, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(res.truth["true_vx"][left], res.truth["true_vx"][right],
                               rtol=1e-9)
    assert res.truth["true_yaw_rate"][left, -1] > 0  # left = counter-clockwise


def test_cruise_force_balance():
    """Steady straight cruise at 100 km/h: the tyres' net longitudinal force equals the
    aerodynamic drag (rolling resistance acts as a torque on each wheel, not through Fx), and
    the equilibrium found by ``cruise_point`` holds: no drift in speed or throttle."""
    plant = Plant(VP)
    v0 = np.array([100 / 3.6])
    s, thr0 = plant.cruise_point(v0)
    from vehicle.driver import SpeedController

    ctl = SpeedController(1, initial_throttle=thr0)
    dt = 0.001
    fx, thr_seen = [], []
    for k in range(3000):
        thr, brk = ctl(v0, s.vx_m_s, dt)
        out = plant.step(s, np.zeros(1), thr, brk, np.ones(1), dt, tcu_due=k % 10 == 0)
        fx.append(out.fx_n.sum())
        thr_seen.append(thr[0])
    v = s.vx_m_s[0]
    drag = 0.5 * VP.air_density_kg_m3 * VP.drag_coefficient * VP.frontal_area_m2 * v**2
    assert np.mean(fx[1000:]) == pytest.approx(drag, rel=0.02)
    assert v == pytest.approx(v0[0], abs=0.02)
    assert abs(thr_seen[-1] - thr0[0]) < 0.01


def test_braking_to_standstill_never_reverses_wheels():
    plant = Plant(VP)
    s = plant.steady_state(np.array([3.0, 0.0]))  # rolling at 3 m/s, and standing
    dt = 0.001
    w_min, vx = np.inf, []
    for k in range(4000):
        plant.step(s, np.zeros(2), np.zeros(2), np.ones(2), np.ones(2), dt, tcu_due=k % 10 == 0)
        w_min = min(w_min, s.wheel_speed_rad_s.min())
        vx.append(s.vx_m_s.copy())
    vx = np.array(vx)
    assert w_min >= 0.0
    assert np.isfinite(vx).all()
    assert np.abs(vx[-1]).max() < 0.01  # stopped, and stays stopped
    assert vx.min() > -0.01  # the brakes never push the car backwards


def test_launch_from_rest_to_120():
    """From rest, full throttle: through the gears to 100+ km/h on dry road, finite everywhere.

    On mu = 0.3 the driven front wheels spin (their speed exceeds the car's) yet stay finite.
    """
    scen = [Scenario(manoeuvre="launch", speed_kmh=120, mu=mu, duration_s=14.0)
            for mu in (1.0, 0.3)]
    res = simulate_batch(scen, VP)
    vx = res.truth["true_vx"]
    assert vx[0, -1] > 100 / 3.6
    gears = res.diagnostics["gear"][0]
    assert gears[0] == 1 and gears.max() >= 4
    assert np.all(np.diff(gears[gears > 0]) >= 0)  # upshifts only while accelerating
    eng = res.diagnostics["engine_speed_rad_s"]
    assert eng.max() <= VP.powertrain.max_engine_speed_rad_s * 1.02
    assert eng.min() >= 0.8 * VP.powertrain.idle_speed_rad_s
    for name, arr in res.ideal.items():
        assert np.isfinite(arr).all(), name
    k = int(5.0 * 200)
    w_front = res.ideal["wheel_speed_fl"][1, k * 5] * VP.wheel_radius_m
    assert w_front > 1.1 * vx[1, k]
    assert vx[1, -1] > 5.0  # still accelerates, at roughly the friction limit
