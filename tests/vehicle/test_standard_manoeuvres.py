"""Standard manoeuvres (vehicle.profiles, vehicle.grids.standard_grid): definitions (timing,
amplitude, rates) and the physics each must show in the plant."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from vehicle.config import ConfigError
from vehicle.grids import grid, standard_grid
from vehicle.manoeuvres import RUN_IN_S, Scenario
from vehicle.params import load_vehicle
from vehicle.profiles import (
    DWELL_S,
    SINE_DWELL_FREQUENCY_HZ,
    STAND_S,
    random_steer_profile,
    sine_dwell_period_s,
    sine_dwell_steer,
    sine_dwell_yaw_ratios,
    steady_state_steering_wheel_angle_rad,
    stop_and_go_target,
)
from vehicle.simulate import simulate_batch

VP = load_vehicle()
G = 9.81


def test_sine_with_dwell_timing_and_amplitude():
    a = 2.0
    p = 1 / SINE_DWELL_FREQUENCY_HZ
    assert sine_dwell_steer(0.25 * p, a) == pytest.approx(a)  # first peak
    assert sine_dwell_steer(0.5 * p, a) == pytest.approx(0.0, abs=1e-12)  # sign change
    # The dwell: -A held from the second peak for 500 ms.
    held = sine_dwell_steer(np.linspace(0.75 * p, 0.75 * p + DWELL_S, 51), a)
    assert np.all(held == -a)
    # Then the last quarter period back to zero, and zero after.
    assert sine_dwell_steer(0.875 * p + DWELL_S, a) == pytest.approx(-a * math.sin(math.pi / 4))
    assert sine_dwell_steer(np.array([p + DWELL_S, p + DWELL_S + 3.0]), a).tolist() == [0, 0]
    # Continuous: no step larger than the sine's slope allows at 1 ms.
    tm = np.arange(0, p + DWELL_S + 0.5, 1e-3)
    assert np.abs(np.diff(sine_dwell_steer(tm, a))).max() <= 2 * math.pi / p * a * 1e-3 * 1.001
    assert sine_dwell_period_s() == pytest.approx(p + DWELL_S)


def test_sine_dwell_yaw_ratio_criteria_on_a_known_signal():
    t = np.arange(0, 10, 0.005)
    start = 2.0
    end = start + sine_dwell_period_s()
    # First lobe +0.2 rad/s, second lobe peak -0.5 rad/s, then a decay with time constant 1 s.
    r = np.where(t < start + 0.5 / SINE_DWELL_FREQUENCY_HZ, 0.2, -0.5)
    r = np.where(t < start, 0.0, r)
    r = np.where(t > end, -0.5 * np.exp(-(t - end)), r)
    r1, r175 = sine_dwell_yaw_ratios(t, r, start)
    assert r1 == pytest.approx(math.exp(-1.0), rel=1e-3)
    assert r175 == pytest.approx(math.exp(-1.75), rel=1e-3)
    with pytest.raises(ValueError, match="1.75 s after"):
        sine_dwell_yaw_ratios(t[t < end + 1.0], r[t < end + 1.0], start)


def test_steady_state_angle_is_the_single_track_formula():
    v = 80 / 3.6
    d = steady_state_steering_wheel_angle_rad(VP, v, 4.0)
    # Neutral steer would need i L ay / v^2; this sedan understeers, so more.
    neutral = VP.steering_ratio * VP.wheelbase_m * 4.0 / v**2
    assert d > neutral
    assert steady_state_steering_wheel_angle_rad(VP, v, 8.0) == pytest.approx(2 * d)


def test_random_steer_profile_std_band_and_seed():
    w = random_steer_profile(7, 60.0, 0.5, 0.5)
    assert np.std(w) == pytest.approx(0.5) and abs(np.mean(w)) < 1e-12
    assert np.array_equal(w, random_steer_profile(7, 60.0, 0.5, 0.5))
    assert not np.array_equal(w, random_steer_profile(8, 60.0, 0.5, 0.5))
    # Band-limited: power above 5 Hz (10x the corner) is below 1 % of the total.
    spec = np.abs(np.fft.rfft(w)) ** 2
    f = np.fft.rfftfreq(w.size, 0.01)
    assert spec[f > 5.0].sum() < 0.01 * spec.sum()


def test_stop_and_go_target_has_standstill_segments():
    v = np.array([10.0])
    tm = np.arange(0, 40, 0.01)
    target = np.array([stop_and_go_target(np.array([x]), v)[0] for x in tm])
    stand = target < 0  # the held brake (STANDSTILL_TARGET_M_S)
    assert stand[: int(STAND_S / 0.01)].all() and target.max() == pytest.approx(10.0)
    assert stand[int(STAND_S / 0.01) + 1:].any()  # and again after the cruise
    # Ramps at the stated rates while moving.
    moving = target >= 0
    steps = np.diff(target)[moving[1:] & moving[:-1]]
    assert np.abs(steps).max() <= 2.0 * 0.01 + 1e-12


def test_new_fields_stay_out_of_old_rows_and_are_validated():
    row = Scenario(manoeuvre="jturn", speed_kmh=50.0, mu=1.0).as_row()
    assert "deceleration_m_s2" not in row
    row = Scenario(manoeuvre="brake_in_turn", speed_kmh=50.0, mu=1.0,
                   steering_wheel_angle_deg=20.0, deceleration_m_s2=5.0).as_row()
    assert row["deceleration_m_s2"] == 5.0
    with pytest.raises(ConfigError, match="deceleration_m_s2"):
        Scenario(manoeuvre="brake_in_turn", speed_kmh=50.0, mu=1.0, deceleration_m_s2=0.0)
    names = {s.manoeuvre for s in grid("robustness")}
    assert names == {"sine_dwell", "jturn", "brake_in_turn", "slalom", "random_steer",
                     "launch", "stop_and_go", "everyday", "dlc", "circle", "reverse"}


@pytest.fixture(scope="module")
def standard_runs():
    """The standard grid's short manoeuvres in one batch (random steer shortened to 12 s)."""
    sc = [s for s in standard_grid() if s.manoeuvre not in ("launch", "stop_and_go",
                                                            "everyday", "circle", "reverse")]
    sc = [dataclasses.replace(s, duration_s=12.0) if s.manoeuvre == "random_steer" else s
          for s in sc]
    return {s.manoeuvre: i for i, s in enumerate(sc)}, sc, simulate_batch(sc, VP)


def _trace(res, sc, i, key, table="truth"):
    n = int(round(sc[i].record_duration_s * 200)) + 1
    return getattr(res, table)[key][i][:n]


@pytest.mark.slow
def test_standard_manoeuvres_in_the_plant(standard_runs):
    idx, sc, res = standard_runs
    t = res.t
    # Sine with dwell: the steering follows the definition. With the throttle released at the
    # steering start, as the standard asks, the sedan (the plant has no ESC) is not laterally
    # stable at 6.5 x the 0.3 g angle: the yaw rate 1.0 s after the steer is above 35 % of
    # its peak (lift-off oversteer; measured 0.46, sideslip 23 deg). It does meet both
    # criteria at 5 x (tests/vehicle/test_sine_dwell_release.py).
    i = idx["sine_dwell"]
    sw = _trace(res, sc, i, "steering_wheel_angle", "diagnostics")
    tt = t[: sw.size]
    expected = sine_dwell_steer(np.maximum(tt - RUN_IN_S, 0), math.radians(
        sc[i].steering_wheel_angle_deg))
    assert np.abs(sw - expected).max() < 1e-9
    r1, r175 = sine_dwell_yaw_ratios(tt, _trace(res, sc, i, "true_yaw_rate"), RUN_IN_S)
    assert r1 > 0.35
    # Step steer (ISO 7401): 400 deg/s ramp, steady ay near the 4 m/s^2 it was sized for.
    i = idx["jturn"]
    sw = _trace(res, sc, i, "steering_wheel_angle", "diagnostics")
    rate = np.degrees(np.abs(np.diff(sw)).max() * 200)
    assert rate == pytest.approx(400.0, rel=0.01)
    ay_end = _trace(res, sc, i, "ay_m_s2", "diagnostics")[-200:].mean()
    assert ay_end == pytest.approx(4.0, rel=0.1)
    # Braking in a turn (ISO 7975): the car decelerates at about the set 4 m/s^2 from its
    # steady turn, down to rest.
    i = idx["brake_in_turn"]
    vx = _trace(res, sc, i, "true_vx")
    t_brake = RUN_IN_S + sc[i].steering_wheel_angle_deg / sc[i].steering_rate_deg_s + 4.0
    k0, k1 = np.searchsorted(t, [t_brake + 1.0, t_brake + 3.0])
    slope = (vx[k1] - vx[k0]) / (t[k1] - t[k0])
    assert slope == pytest.approx(-4.0, rel=0.15)
    assert vx[-1] < 0.5
    # Slalom: the yaw rate alternates with the steering's 0.5 Hz (about 2 sign changes/s).
    i = idx["slalom"]
    r = _trace(res, sc, i, "true_yaw_rate")[int(4 * 200):]
    changes = np.count_nonzero(np.diff(np.sign(r)) != 0)
    assert changes == pytest.approx(2 * 0.5 * r.size / 200, abs=2)
    # Random steer: every run stays finite and below the friction limit.
    i = idx["random_steer"]
    assert np.abs(_trace(res, sc, i, "ay_m_s2", "diagnostics")).max() < 1.05 * G


@pytest.mark.slow
def test_stop_and_go_and_everyday_drive_have_standstills():
    # 30 km/h: one stop-and-go cycle (stand, accelerate, cruise, brake) is 17.8 s.
    sc = [dataclasses.replace(s, duration_s=21.0, speed_kmh=30.0) for s in standard_grid()
          if s.manoeuvre in ("stop_and_go", "everyday")]
    res = simulate_batch(sc, VP)
    for i, s in enumerate(sc):
        vx = res.truth["true_vx"][i]
        assert vx[0] == 0.0  # from rest
        at_rest = np.abs(vx) < 0.05
        assert at_rest.sum() >= 2.0 * 200  # at least 2 s standing
        assert vx.max() > 0.5 * s.speed_m_s and np.isfinite(vx).all()
    # Stop-and-go: it stops again after cruising (a second standstill after the first move).
    vx = res.truth["true_vx"][0]
    moving = np.flatnonzero(vx > 1.0)
    assert (np.abs(vx[moving[0]:]) < 0.05).any()


@pytest.mark.slow
def test_iso4138_constant_speed_understeer_gradient_and_the_03g_angle():
    """ISO 4138, constant-speed method: steady turns at 80 km/h with fixed steering angles.

    ``K = delta / ay - L r / (v ay)`` per run (road-wheel delta = swa / i). Physics checks: the
    sedan understeers (K > 0); in the linear range K is close to the single-track formula from
    the static axle stiffnesses, a little above it (load transfer lowers the axles' effective
    stiffness); K grows with ay. The slowly-increasing-steer angle for 0.3 g (the sine with
    dwell's unit) is the steady-state angle plus the lag of the response behind a 13.5 deg/s
    ramp: above it, by less than 0.3 s of ramp.
    """
    from vehicle.driver import understeer_gradient_rad_s2_m
    from vehicle.grids import slowly_increasing_steer_angle_rad

    angles = np.array([4.0, 8.0, 16.0, 24.0])
    sc = [Scenario(manoeuvre="jturn", speed_kmh=80.0, mu=1.0, steering_wheel_angle_deg=a,
                   steering_rate_deg_s=100.0, duration_s=6.0) for a in angles]
    res = simulate_batch(sc, VP)
    ay = res.diagnostics["ay_m_s2"][:, -100:].mean(axis=1)
    r = res.truth["true_yaw_rate"][:, -100:].mean(axis=1)
    v = res.truth["true_vx"][:, -100:].mean(axis=1)
    delta = np.radians(angles) / VP.steering_ratio
    k = (delta - VP.wheelbase_m * r / v) / ay
    k_lin = understeer_gradient_rad_s2_m(VP)
    assert np.all(k > 0)
    assert k_lin <= k[0] <= 1.15 * k_lin
    assert np.all(np.diff(k) > 0)
    # The 0.3 g angle of the slowly increasing steer against the steady states' angle at 0.3 g.
    steady = np.interp(0.3 * G, ay, angles)
    sis = math.degrees(slowly_increasing_steer_angle_rad(VP))
    assert steady < sis < steady + 13.5 * 0.3


@pytest.mark.slow
def test_iso4138_constant_radius_holds_the_circle_and_gives_the_understeer_gradient():
    """ISO 4138 constant-radius method, R = 40 m, speed raised at 0.5 m/s^2 to 55 km/h.

    At constant R the single-track steady state is ``delta = L / R + K ay``: the fit's
    intercept is the kinematic (Ackermann) angle L / R, its slope the understeer gradient. The
    slope sits above the linear formula's K: load transfer, and the drive force the ramp puts
    on this front-driven car's steered axle (measured: 1.73e-3 rad/(m/s^2) at 0.5 m/s^2 and
    1.46e-3 at 0.15 m/s^2, against 1.13e-3 from the static stiffnesses). Left and right mirror.
    """
    from vehicle.driver import understeer_gradient_rad_s2_m
    from vehicle.manoeuvres import CircleProgram

    sc = [Scenario(manoeuvre="circle", speed_kmh=55.0, mu=1.0, radius_m=40.0,
                   speed_ramp_m_s2=0.5, direction=d) for d in ("left", "right")]
    res = simulate_batch(sc, VP)
    d = res.diagnostics
    follower = CircleProgram(sc, VP).driver
    e, _ = follower.errors(d["x_m"].T, d["y_m"].T, d["yaw_rad"].T)
    settled = res.t >= RUN_IN_S + 3.0
    assert np.abs(e[settled]).max() < 0.1  # the radius is held to 10 cm
    fits = []
    for i, sign in enumerate((1.0, -1.0)):
        ay = sign * d["ay_m_s2"][i]
        delta = sign * d["steering_wheel_angle"][i] / VP.steering_ratio
        band = settled & (ay > 1.0) & (ay < 3.5)
        fits.append(np.polyfit(ay[band], delta[band], 1))
    k_lin = understeer_gradient_rad_s2_m(VP)
    for slope, intercept in fits:
        assert intercept == pytest.approx(VP.wheelbase_m / 40.0, rel=0.02)
        assert k_lin < slope < 1.6 * k_lin
    assert fits[0][0] == pytest.approx(fits[1][0], rel=0.02)
    assert res.truth["true_vx"][0][-1] == pytest.approx(55 / 3.6, rel=0.03)
