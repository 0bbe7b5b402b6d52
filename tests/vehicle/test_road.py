"""Roads as physics: gravity on bank and grade, friction steps, split friction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle.config import ConfigError
from vehicle.manoeuvres import RUN_IN_S, Scenario
from vehicle.params import GRAVITY_M_S2, load_vehicle, roll_gradient_rad_per_m_s2
from vehicle.plant import Plant
from vehicle.road import FLAT_ROAD, Road, RoadBatch
from vehicle.simulate import simulate_batch
from vehicle.tyre import cornering_stiffness, peak_friction

VP = load_vehicle("sedan_d")
G = GRAVITY_M_S2


def drive(road: Road, speed_m_s: float, seconds: float, *, brake: float = 0.0,
          steering: float = 0.0, mu: float = 1.0, dt: float = 1e-3):
    """Step one car through ``seconds`` with fixed pedals and steering; (plant, state, outs)."""
    plant = Plant(VP)
    state, _ = plant.cruise_point(np.array([speed_m_s]))
    batch = RoadBatch([road], np.array([mu]), plant.wheel_x, plant.wheel_y)
    gravity = None if batch.flat else (batch.g_plane_x, batch.g_plane_y, batch.g_normal)
    outs, states = [], []
    for k in range(int(round(seconds / dt))):
        mu_w = batch.mu if batch.uniform else batch.wheel_mu(k * dt, state.x_m, state.y_m,
                                                              state.yaw_rad)
        outs.append(plant.step(state, np.array([steering]), np.array([0.0]), np.array([brake]),
                               mu_w, dt, tcu_due=k % 10 == 0, gravity=gravity))
        states.append(state.copy())
    return plant, states, outs


# ------------------------------------------------------------------ the Road type
def test_default_road_and_validation():
    assert Road().is_default and FLAT_ROAD == Road()
    assert Scenario(manoeuvre="jturn", speed_kmh=50, mu=1.0).as_row().keys().isdisjoint(
        {"road_bank_deg"})
    s = Scenario(manoeuvre="jturn", speed_kmh=50, mu=1.0, road={"bank_deg": 2.0})
    assert s.road == Road(bank_deg=2.0) and s.as_row()["road_bank_deg"] == 2.0
    with pytest.raises(ConfigError, match=r"road\.bank_deg: expected >= -15"):
        Road(bank_deg=-40.0)
    with pytest.raises(ConfigError, match=r"road\.mu_right: expected > 0"):
        Road(mu_right=0.0)
    with pytest.raises(ConfigError, match=r"road\.mu_step_to: needs exactly one"):
        Road(mu_step_to=0.3)
    with pytest.raises(ConfigError, match=r"road\.mu_step_to: needs exactly one"):
        Road(mu_step_to=0.3, mu_step_at_m=10.0, mu_step_at_s=1.0)
    with pytest.raises(ConfigError, match="give mu_step_to too"):
        Road(mu_step_at_s=1.0)
    with pytest.raises(ConfigError, match=r"road\.grade_deg: expected a number"):
        Scenario(manoeuvre="jturn", speed_kmh=50, mu=1.0, road={"grade_deg": "steep"})
    with pytest.raises(ConfigError, match=r"road\.camber: unknown key"):
        Scenario(manoeuvre="jturn", speed_kmh=50, mu=1.0, road={"camber": 1.0})


# ------------------------------------------------------------------ bank
def test_bank_at_rest_brakes_held_no_drift_and_gravity_in_ay():
    """At rest with the brakes on, a 1.75 deg bank: the car does not move, the body leans
    downhill to the roll equilibrium K phi = m_s h (g cos(bank) sin(phi) + g sin(bank)), and
    the body IMU reads g sin(bank + phi): about 0.3 m/s^2 from the bank alone (measured
    0.322 m/s^2 in all, with 0.13 deg of roll)."""
    bank = math.radians(1.75)
    plant, states, outs = drive(Road(bank_deg=1.75), 0.0, 3.0, brake=1.0)
    end = states[-1]
    assert abs(end.x_m[0]) == 0.0 and abs(end.y_m[0]) == 0.0 and end.yaw_rad[0] == 0.0
    assert end.vy_m_s[0] == 0.0 and end.vx_m_s[0] == 0.0
    ms, h, k = VP.sprung_mass_kg, plant.h_roll_arm, plant.k_roll.sum()
    phi = 0.0
    for _ in range(50):  # fixed point of the roll equilibrium
        phi = ms * h * G * (math.cos(bank) * math.sin(phi) + math.sin(bank)) / k
    assert end.roll_rad[0] == pytest.approx(phi, rel=1e-3)
    assert phi > 0  # right side (downhill) down
    imu_ay = float(outs[-1].imu_ay_m_s2[0])
    assert imu_ay == pytest.approx(G * math.sin(bank + phi), rel=1e-3)
    assert G * math.sin(bank) == pytest.approx(0.30, abs=0.005)
    assert 0.29 < imu_ay < 0.35
    # The downhill wheels carry more load.
    fz = outs[-1].fz_n[0]
    assert fz[1] > fz[0] and fz[3] > fz[2]
    assert fz.sum() == pytest.approx(VP.mass_kg * G * math.cos(bank), rel=1e-9)


def test_bank_at_speed_steering_that_holds_a_straight_line():
    """Driving straight across a bank needs the tyres to push uphill with m g sin(bank),
    split a : b like any side force at the CoG. The linear single-track model then holds the
    heading (r = 0) with a road-wheel angle of k_us g sin(bank), crabbing downhill at
    vy = -v (m g sin(bank) a / L) / C_r. Checked on the plant at 80 km/h on a 5 deg bank:
    that angle (0.89 deg at the steering wheel) takes the yaw rate of the unsteered car down
    by > 90 % (measured 92 %) and vy is within 10 % of the model's (measured -3.9 %);
    unsteered, the car turns downhill (right)."""
    bank, v = math.radians(5.0), 80 / 3.6
    fzf, fzr = (f / 2 for f in VP.static_axle_load_n)
    cf, cr = 2 * cornering_stiffness(fzf, VP.tyre), 2 * cornering_stiffness(fzr, VP.tyre)
    a, b, L, m = VP.cog_to_front_axle_m, VP.cog_to_rear_axle_m, VP.wheelbase_m, VP.mass_kg
    k_us = m / L * (b / cf - a / cr)
    delta = k_us * G * math.sin(bank)
    vy_model = -v * m * G * math.sin(bank) * a / L / cr
    road = Road(bank_deg=5.0)
    _, free, _ = drive(road, v, 4.0)
    _, held, _ = drive(road, v, 4.0, steering=delta * VP.steering_ratio)
    r_free = np.array([s.yaw_rate_rad_s[0] for s in free[-1000:]])
    r_held = np.array([s.yaw_rate_rad_s[0] for s in held[-1000:]])
    assert r_free.mean() < 0 and free[-1].y_m[0] < 0  # turns and drifts downhill
    assert abs(r_held.mean()) < 0.1 * abs(r_free.mean())
    vy = np.mean([s.vy_m_s[0] for s in held[-1000:]])
    assert vy == pytest.approx(vy_model, rel=0.10)
    # Mirror: a bank the other way gives the mirrored response.
    _, mirror, _ = drive(Road(bank_deg=-5.0), v, 4.0)
    np.testing.assert_allclose([s.y_m[0] for s in mirror], [-s.y_m[0] for s in free],
                               rtol=1e-6, atol=1e-9)


# ------------------------------------------------------------------ grade
def test_grade_at_rest_ax_reads_gravity():
    plant, states, outs = drive(Road(grade_deg=6.0), 0.0, 1.0, brake=1.0)
    assert states[-1].x_m[0] == 0.0
    assert float(outs[-1].imu_ax_m_s2[0]) == pytest.approx(G * math.sin(math.radians(6.0)),
                                                           rel=1e-12)
    fz = outs[-1].fz_n[0]
    assert fz[2] + fz[3] > plant.fz_static[2] + plant.fz_static[3]  # uphill: rear loaded


def test_grade_throttle_and_ax_at_steady_speed():
    """60 km/h straight on a 4 % (2.29 deg) climb, on the flat and downhill: the speed
    controller holds the speed with more throttle uphill (measured 0.244 / 0.131 / 0, the
    downhill run brakes lightly); the IMU reads g sin(grade) on top of the (near zero)
    kinematic ax."""
    grade = math.degrees(math.atan(0.04))
    scen = [Scenario(manoeuvre="jturn", speed_kmh=60.0, mu=1.0, steering_wheel_angle_deg=0.0,
                     duration_s=14.0, road=Road(grade_deg=g)) for g in (grade, 0.0, -grade)]
    res = simulate_batch(scen, VP)
    last = slice(-400, None)
    thr = res.diagnostics["throttle"][:, last].mean(axis=1)
    assert thr[0] > thr[1] > thr[2]
    for i, g in enumerate((grade, 0.0, -grade)):
        assert res.truth["true_vx"][i, last].mean() == pytest.approx(60 / 3.6, abs=0.1)
        ax_kin = res.diagnostics["ax_m_s2"][i, last].mean()
        assert abs(ax_kin) < 0.02
        imu = res.ideal["ax"][i, -2000:].mean()
        assert imu - ax_kin == pytest.approx(G * math.sin(math.radians(g)), abs=0.02)
        # The run starts in equilibrium on its grade (cruise_point takes the slope): no speed
        # transient in the run-in, and the start throttle is the one the controller ends with.
        # Not downhill: there the car needs the brakes, which cruise_point does not preset
        # (measured: 0.22 m/s overspeed in the run-in at -4 %).
        if g < 0:
            continue
        k = int(RUN_IN_S * 200)
        vx = res.truth["true_vx"][i, :k]
        assert np.abs(vx - 60 / 3.6).max() < 0.02, g
        assert res.diagnostics["throttle"][i, 1] == pytest.approx(thr[i], abs=0.01), g


# ------------------------------------------------------------------ friction changes
def test_mu_step_in_time_limits_ay_from_the_step_on():
    """A saturating J-turn on mu = 1 that meets mu = 0.3 at t = 6 s: before the step |ay|
    reaches more than 0.8 g, after it (once the relaxation has passed) never more than
    1.05 x 0.3 g x the tyre's peak coefficient; the truth channel steps with it."""
    scen = Scenario(manoeuvre="jturn", speed_kmh=60.0, mu=1.0, steering_wheel_angle_deg=120.0,
                    duration_s=9.0, road=Road(mu_step_to=0.3, mu_step_at_s=6.0))
    res = simulate_batch([scen], VP)
    t = res.t
    ay = np.abs(res.diagnostics["ay_cog_m_s2"][0])
    assert ay[(t > RUN_IN_S + 1) & (t < 6.0)].max() > 0.8 * G
    fz = np.linspace(1.0, max(VP.static_axle_load_n) / 2, 50)
    peak = float(peak_friction(fz, VP.tyre)[1].max())
    assert ay[t > 6.5].max() <= 1.05 * 0.3 * peak * G
    assert ay[t > 6.5].max() > 0.7 * 0.3 * G  # still turning at the new limit (0.88 measured)
    mu = res.truth["mu"][0]
    assert (mu[t < 6.0] == 1.0).all() and (mu[t >= 6.0 + 0.005] == 0.3).all()


def test_mu_step_in_distance_wheel_by_wheel():
    """Straight at 20 m/s onto mu 0.3 at x = 50 m: the front wheels cross first, the rear a
    wheelbase later; the truth mu (mean of the four) is 0.65 while only the front ones are
    on the new surface."""
    _, states, _ = drive(Road(mu_step_to=0.3, mu_step_at_m=50.0), 20.0, 3.5)
    plant = Plant(VP)
    batch = RoadBatch([Road(mu_step_to=0.3, mu_step_at_m=50.0)], np.array([1.0]),
                      plant.wheel_x, plant.wheel_y)
    x = np.array([s.x_m[0] for s in states])
    mu = np.array([batch.wheel_mu(0.0, s.x_m, s.y_m, s.yaw_rad)[0].mean() for s in states])
    a, b = VP.cog_to_front_axle_m, VP.cog_to_rear_axle_m
    assert (mu[x + a < 50.0] == 1.0).all()
    assert (mu[(x + a >= 50.0) & (x - b < 50.0)] == 0.65).all()
    assert (mu[x - b >= 50.0] == 0.3).all()
    assert ((x + a >= 50.0) & (x - b < 50.0)).sum() > 100  # about L / v = 0.14 s of steps


def test_split_mu_braking_yaws_towards_the_high_friction_side():
    """Straight braking from 90 km/h (pedal 0.3, no ABS, no steering correction) with mu 1.0
    on the left and 0.2 on the right: the right wheels lock, the left brakes pull harder, the
    car yaws left (towards the high-mu side; measured 30 deg in 1 s); mirrored, it yaws right
    by the same amount. It loses more speed than on mu 0.2 alone and less than on mu 1.0."""
    left_high = drive(Road(mu_right=0.2), 25.0, 1.0, brake=0.3, mu=1.0)[1]
    right_high = drive(Road(mu_right=1.0), 25.0, 1.0, brake=0.3, mu=0.2)[1]
    yaw_l = np.array([s.yaw_rad[0] for s in left_high])
    yaw_r = np.array([s.yaw_rad[0] for s in right_high])
    assert yaw_l[-1] > math.radians(1.0)
    assert left_high[-1].yaw_rate_rad_s[0] > 0
    np.testing.assert_allclose(yaw_r, -yaw_l, rtol=1e-6, atol=1e-9)
    def speed(st) -> float:  # the car has turned: compare speeds, not body vx
        return float(np.hypot(st.vx_m_s[0], st.vy_m_s[0]))

    v_split = speed(left_high[-1])
    v_low = speed(drive(FLAT_ROAD, 25.0, 1.0, brake=0.3, mu=0.2)[1][-1])
    v_high = speed(drive(FLAT_ROAD, 25.0, 1.0, brake=0.3, mu=1.0)[1][-1])
    assert v_high < v_split < v_low


def test_road_ratio_of_roll_gradient_sanity():
    # The bank test's equilibrium uses the same arm and stiffness as the roll gradient.
    plant = Plant(VP)
    ms, h, k = VP.sprung_mass_kg, plant.h_roll_arm, plant.k_roll.sum()
    assert ms * h / (k - ms * G * h) == pytest.approx(roll_gradient_rad_per_m_s2(VP), rel=1e-12)
