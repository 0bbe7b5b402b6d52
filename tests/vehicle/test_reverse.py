"""Reversing at parking speed (issue 10 item 2): reverse gear, signed speed control and
standstill hold, and the kinematics of a reversing car."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle.config import ConfigError, to_mapping
from vehicle.driver import axle_cornering_stiffness_n_rad, understeer_gradient_rad_s2_m
from vehicle.manoeuvres import RUN_IN_S, Scenario
from vehicle.params import GRAVITY_M_S2, load_vehicle, vehicle_from_mapping
from vehicle.powertrain import REVERSE_GEAR, Powertrain
from vehicle.profiles import (
    REVERSE_MAX_KMH,
    STAND_S,
    STANDSTILL_TARGET_M_S,
    reverse_phases_s,
    reverse_steer,
    reverse_target,
)
from vehicle.simulate import simulate, simulate_batch

VP = load_vehicle("sedan_d")
SPEED_KMH = 5.4  # 1.5 m/s
AMP_DEG, RATE_DEG_S = 90.0, 200.0


def test_reverse_ratio_is_negative_and_the_schedule_keeps_reverse():
    pt = Powertrain(VP.powertrain)
    gears = np.array([REVERSE_GEAR, 0, 1, 2, 5])
    ratio = pt.ratio(gears)
    assert ratio[0] == VP.powertrain.reverse_gear_ratio * VP.powertrain.final_drive_ratio < 0
    np.testing.assert_array_equal(ratio[1:], pt.ratios[[0, 1, 2, 5]])
    # Whatever the speed (either sign) and throttle, the schedule leaves reverse alone and
    # still shifts the forward gears.
    kept = pt.scheduled_gear(np.array([REVERSE_GEAR] * 3 + [1]), np.array([-3.0, 0.0, 30.0, 30.0]),
                             np.array([0.0, 1.0, 0.5, 0.5]), np.full(4, 10.0))
    assert kept.tolist() == [REVERSE_GEAR] * 3 + [2]
    data = to_mapping(VP)
    data["powertrain"]["reverse_gear_ratio"] = 3.2
    with pytest.raises(ConfigError, match=r"powertrain\.reverse_gear_ratio: expected < 0 .*"
                                          r"got 3\.2"):
        vehicle_from_mapping(data)


def test_reverse_profile_phases_and_validation():
    v, amp, rate = 1.5, math.radians(AMP_DEG), math.radians(RATE_DEG_S)
    ph = reverse_phases_s(v, amp, rate)
    at_speed, steer, held, back, straight, brake, rest = (float(x) for x in ph)
    assert at_speed < steer < held < back < straight < brake < rest
    a, r, s = np.array([amp]), np.array([rate]), np.array([v])
    # At rest before the start and after the stop: the hold target, against reverse.
    for tm in (0.0, rest + 0.01, rest + 5.0):
        assert reverse_target(tm, a, r, s)[0] == -STANDSTILL_TARGET_M_S > 0
    # Reversing: negative targets, the full speed between reaching it and braking.
    assert reverse_target(0.5 * at_speed, a, r, s)[0] == pytest.approx(-0.5 * v)
    assert reverse_target(0.5 * (held + back), a, r, s)[0] == -v
    assert reverse_target(0.5 * (brake + rest), a, r, s)[0] == pytest.approx(-0.5 * v)
    # Steering: 0, ramp at the rate, hold the amplitude, back to 0.
    assert reverse_steer(steer - 0.01, a, r, s)[0] == 0.0
    assert reverse_steer(steer + 0.1, a, r, s)[0] == pytest.approx(0.1 * rate)
    assert reverse_steer(0.5 * (held + back), a, r, s)[0] == amp
    assert reverse_steer(straight + 0.01, a, r, s)[0] == 0.0
    sc = Scenario(manoeuvre="reverse", speed_kmh=SPEED_KMH, mu=1.0,
                  steering_wheel_angle_deg=AMP_DEG, steering_rate_deg_s=RATE_DEG_S)
    assert sc.record_duration_s == pytest.approx(RUN_IN_S + rest + STAND_S, abs=1e-3)
    with pytest.raises(ConfigError, match=rf"speed_kmh: expected 0 < speed <= "
                                          rf"{REVERSE_MAX_KMH:g} \[km/h\].*got 20"):
        Scenario(manoeuvre="reverse", speed_kmh=20.0, mu=1.0)


@pytest.fixture(scope="module")
def reversing():
    """Reversing at 1.5 m/s, the wheel turned 90 deg left / right, on the flat and on a 4 deg
    grade both ways (uphill along +x: reversing goes downhill; and the other way)."""
    kw = dict(manoeuvre="reverse", speed_kmh=SPEED_KMH, mu=1.0,
              steering_wheel_angle_deg=AMP_DEG, steering_rate_deg_s=RATE_DEG_S, seed=5)
    sc = [Scenario(direction="left", **kw), Scenario(direction="right", **kw),
          Scenario(road={"grade_deg": 4.0}, **kw), Scenario(road={"grade_deg": -4.0}, **kw)]
    return sc, simulate_batch(sc, VP)


@pytest.mark.slow
def test_reversing_drives_backwards_in_reverse_gear(reversing):
    sc, res = reversing
    t = res.t
    _, _, held, back, *_ = reverse_phases_s(1.5, math.radians(AMP_DEG), math.radians(RATE_DEG_S))
    during = (t >= RUN_IN_S + held) & (t < RUN_IN_S + back)
    for i in range(len(sc)):
        vx = res.truth["true_vx"][i]
        assert (res.diagnostics["gear"][i] == REVERSE_GEAR).all()
        # Backwards while the wheel is held (uphill the speed controller lags), never
        # forwards (moving off uphill the car rolls back with the slope by under 1 mm/s,
        # measured 0.6 mm/s, before the drive takes over).
        assert np.all(vx[during] < -0.5)
        assert vx.max() < 0.02
        if sc[i].road.is_flat:  # on the flat at the target speed (measured within 2 %)
            assert np.abs(vx[during] + 1.5).max() < 0.05 * 1.5
        # The engine drives the car backwards through the converter: turbine forwards.
        assert (res.diagnostics["engine_speed_rad_s"][i] > 0).all()


@pytest.mark.slow
def test_reversing_yaw_rate_is_kinematic_with_the_trailing_axle_correction(reversing):
    """At constant steering and low speed the yaw rate is the kinematic r = vx tan(delta) / L:
    negative for a left-turned wheel going backwards. The linear single-track model's steady
    state (axle slip angles from the lateral forces m vx r, split b : a) gives
    r = vx delta / (L + K vx |vx|): backwards the steered axle trails, so the car "oversteers"
    (|r| above the kinematic value by K vx^2 / (L - K vx^2), 9e-4 here; forwards it is below).
    The other term the tyres add is the front axle's longitudinal force Fx at the steer angle
    (its side component Fx sin(delta) must be balanced by slip): at constant speed Fx is at
    most the rolling resistance f_rr m g, a relative change of at most f_rr m g / C_f
    (1.8e-3 here). So |r / r_kin - 1 - K v^2 / (L - K v^2)| <= f_rr m g / C_f, over the
    last 3 s of the 6 s hold (measured 1.35e-3 against the 0.93e-3 of the linear term)."""
    sc, res = reversing
    t = res.t
    _, _, _, back, *_ = reverse_phases_s(1.5, math.radians(AMP_DEG), math.radians(RATE_DEG_S))
    sel = (t >= RUN_IN_S + back - 3.0) & (t < RUN_IN_S + back)
    L = VP.wheelbase_m
    k_us = understeer_gradient_rad_s2_m(VP)
    c_f = axle_cornering_stiffness_n_rad(VP)[0]
    bound = VP.rolling_resistance_coefficient * VP.mass_kg * GRAVITY_M_S2 / c_f
    rates = []
    for i in (0, 1):
        vx = res.truth["true_vx"][i, sel]
        delta = res.diagnostics["steering_wheel_angle"][i, sel] / VP.steering_ratio
        r = res.truth["true_yaw_rate"][i, sel]
        r_kin = np.mean(vx * np.tan(delta)) / L
        v2 = float(np.mean(vx)) ** 2
        excess = float(np.mean(r)) / r_kin - 1.0
        assert abs(excess - k_us * v2 / (L - k_us * v2)) <= bound
        rates.append(float(np.mean(r)))
    left, right = rates
    assert left < 0 < right  # wheel left, going backwards: the car yaws clockwise
    assert left == pytest.approx(-right, rel=1e-9)  # mirror symmetry


@pytest.mark.slow
def test_reversing_stops_and_the_signed_hold_keeps_the_car_still(reversing):
    """After braking to rest the car stands still, on the flat and on a 4 deg grade either
    way: speed exactly 0 and no creep, though the engine idles in reverse (its converter
    pushes backwards) and gravity pulls it down the slope. The IMU reads the grade's
    g sin(grade) at rest."""
    sc, res = reversing
    t = res.t
    phases = reverse_phases_s(1.5, math.radians(AMP_DEG), math.radians(RATE_DEG_S))
    brake, rest = float(phases[-2]), float(phases[-1])
    for i, s in enumerate(sc):
        # From the first sample at rest after braking began: still to the end of the record,
        # which comes within 1 s of the profile's stop (uphill the controller lags: measured
        # 0.32 s) and leaves at least 1.5 s of standing.
        braking = np.flatnonzero(t >= RUN_IN_S + brake)
        first = braking[np.flatnonzero(res.truth["true_vx"][i, braking] == 0.0)[0]]
        assert t[first] <= RUN_IN_S + rest + 1.0, s.road
        still = t >= t[first]
        assert still.sum() >= 1.5 * 200
        vx = res.truth["true_vx"][i, still]
        x, y = res.diagnostics["x_m"][i, still], res.diagnostics["y_m"][i, still]
        assert (vx == 0.0).all(), s.road
        assert np.ptp(x) == 0.0 and np.ptp(y) == 0.0, s.road
        assert res.diagnostics["x_m"][i, -1] < -10.0  # it did reverse, over 10 m
        assert (res.diagnostics["brake"][i, still] > 0.05).all()
    g = GRAVITY_M_S2
    for i in (2, 3):
        grade = math.radians(sc[i].road.grade_deg)
        yaw = res.diagnostics["yaw_rad"][i, -1]
        # The car's heading after the arc turns the slope into body axes (cos yaw).
        imu_ax = res.ideal["ax"][i, -500:].mean()
        assert imu_ax == pytest.approx(g * math.sin(grade) * math.cos(yaw), rel=1e-3)


@pytest.mark.slow
def test_reversing_sensor_streams_gear_and_esp_speed():
    """The sensor streams of a reversing run: the gear channel reads reverse throughout and
    the ESP's vx (from the signed wheel speeds) is negative while reversing."""
    sc = Scenario(manoeuvre="reverse", speed_kmh=SPEED_KMH, mu=1.0, steering_wheel_angle_deg=0.0,
                  seed=3)
    ds = simulate([sc], workers=1)
    s = ds.samples
    assert (s["gear"] == REVERSE_GEAR).all()
    moving = s["true_vx"] < -1.0
    assert moving.sum() > 200
    assert (s.loc[moving, "vx"] < 0).all()
    assert np.abs(s.loc[moving, "vx"] - s.loc[moving, "true_vx"]).max() < 0.1
