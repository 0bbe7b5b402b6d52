"""The vehicle fleet: every preset tested as physics (loads, linear handling, friction bound)."""

from __future__ import annotations

import numpy as np
import pytest

from vehicle.manoeuvres import Scenario
from vehicle.params import GRAVITY_M_S2, available_presets, load_vehicle
from vehicle.plant import Plant
from vehicle.simulate import simulate_batch
from vehicle.tyre import cornering_stiffness, peak_friction, tyre_forces

PRESETS = available_presets()
#: The classes the fleet must cover (issue 10, item 5), and the sign of each one's understeer
#: gradient (+1 understeer): production cars are set up to understeer.
FLEET = {"sedan_d": 1, "suv": 1, "hatchback": 1, "sports_rwd": 1, "city_car": 1, "bmw_320i": 1}
LINEAR_SPEEDS_KMH = (40.0, 70.0, 100.0)
LINEAR_AY_M_S2 = 0.5


def axle_stiffness(tyre, fz_wheel: float) -> float:
    """Axle cornering stiffness (N/rad) measured on the tyre law: slope of a mirrored pair."""
    a = 1e-4
    fy = [sum(tyre_forces(0.0, s * a, fz_wheel, 1.0, tyre, side)[1] for side in (-1.0, 1.0))
          for s in (1.0, -1.0)]
    return -(fy[0] - fy[1]) / (2 * a)


def bicycle(vp, v: float) -> dict[str, float]:
    """Linear single-track model from the preset's own per-axle tyres at the static loads."""
    fzf, fzr = (f / 2 for f in vp.static_axle_load_n)
    cf, cr = axle_stiffness(vp.tyre_front, fzf), axle_stiffness(vp.tyre_rear, fzr)
    a, b, L, m = vp.cog_to_front_axle_m, vp.cog_to_rear_axle_m, vp.wheelbase_m, vp.mass_kg
    k_us = m / L * (b / cf - a / cr)
    return {"k_us": k_us, "r_gain": v / (L + k_us * v**2), "cf": cf, "cr": cr}


def test_fleet_covers_the_classes():
    assert set(FLEET) == set(PRESETS)


@pytest.fixture(scope="module", params=PRESETS)
def runs(request):
    """Per preset: linear J-turns at three speeds, saturating J-turns on mu 1.0 and 0.5, and
    a step steer (1000 deg/s to 180 deg at 100 km/h)."""
    vp = load_vehicle(request.param)
    scen = []
    for v_kmh in LINEAR_SPEEDS_KMH:
        v = v_kmh / 3.6
        delta = LINEAR_AY_M_S2 / (v * bicycle(vp, v)["r_gain"])
        scen.append(Scenario(manoeuvre="jturn", speed_kmh=v_kmh, mu=1.0,
                             steering_wheel_angle_deg=float(np.degrees(delta * vp.steering_ratio)),
                             steering_rate_deg_s=100.0, duration_s=8.0))
    for mu in (1.0, 0.5):
        scen.append(Scenario(manoeuvre="jturn", speed_kmh=80.0, mu=mu,
                             steering_wheel_angle_deg=150.0, duration_s=8.0))
    scen.append(Scenario(manoeuvre="jturn", speed_kmh=100.0, mu=1.0,
                         steering_wheel_angle_deg=180.0, steering_rate_deg_s=1000.0,
                         duration_s=8.0))
    return vp, simulate_batch(scen, vp)


def test_static_loads_sum_to_weight(runs):
    vp, _ = runs
    fz = Plant(vp).fz_static
    assert fz.sum() == pytest.approx(vp.mass_kg * GRAVITY_M_S2, rel=1e-12)
    # Moment balance about the CoG: front load x a = rear load x b.
    assert (fz[0] + fz[1]) * vp.cog_to_front_axle_m == pytest.approx(
        (fz[2] + fz[3]) * vp.cog_to_rear_axle_m, rel=1e-12)


def test_linear_yaw_rate_gain_matches_bicycle_model(runs):
    """Steady yaw-rate gain within 5 % of the linear single-track model built from the
    preset's own axle stiffnesses; below the neutral-steer v / L for an understeering car."""
    vp, res = runs
    hold = slice(6 * 200, None)
    for i, v_kmh in enumerate(LINEAR_SPEEDS_KMH):
        v = v_kmh / 3.6
        s = res.scenarios[i]
        delta = np.radians(s.steering_wheel_angle_deg) / vp.steering_ratio
        r_ss = res.truth["true_yaw_rate"][i, hold].mean()
        assert r_ss / delta == pytest.approx(bicycle(vp, v)["r_gain"], rel=0.05), v_kmh
        neutral = v / vp.wheelbase_m
        assert np.sign(neutral - r_ss / delta) == FLEET[vp.name], v_kmh


def test_understeer_sign(runs):
    vp, _ = runs
    assert np.sign(bicycle(vp, 20.0)["k_us"]) == FLEET[vp.name]


def test_lateral_acceleration_bounded_by_friction(runs):
    """|ay| <= 1.05 mu g mu_peak, mu_peak the largest peak coefficient of the preset's tyres
    at a wheel load between 0 and the static one (the load sensitivity raises it on the
    unloaded inner wheels); the saturating turn must also reach at least 80 % of mu g. ``ay``
    is the whole car's CoG acceleration (net force / mass): the rear-driven SUV spins on
    mu 0.5 under the speed controller's throttle, and the roll axis then swings well past it."""
    vp, res = runs
    fz = np.linspace(1.0, max(vp.static_axle_load_n) / 2, 50)
    peak = max(float(peak_friction(fz, t)[1].max()) for t in vp.axle_tyres)
    for i in (3, 4):
        mu = res.scenarios[i].mu
        ay = np.abs(res.diagnostics["ay_cog_m_s2"][i])
        assert ay.max() <= 1.05 * mu * peak * GRAVITY_M_S2, (vp.name, mu)
        assert ay.max() >= 0.8 * mu * GRAVITY_M_S2, (vp.name, mu)


def test_step_steer_stays_finite(runs):
    vp, res = runs
    i = 5
    for name in ("true_vx", "true_vy", "true_yaw_rate", "true_roll"):
        assert np.isfinite(res.truth[name][i]).all(), (vp.name, name)
    assert res.diagnostics["fz_min_n"][i].min() >= 0.0
    assert res.truth["true_yaw_rate"][i, -1] > 0  # still turning left


def test_sports_car_has_the_real_cars_axle_stiffness():
    """DESIGN.md: real cars with 43-52 % on the front axle and 110 / 180 kN/rad front / rear;
    sports_rwd reproduces that with staggered tyres (a stiffer rear axle)."""
    vp = load_vehicle("sports_rwd")
    f, r = vp.static_axle_load_n
    assert 0.43 <= f / (f + r) <= 0.52
    assert not vp.same_tyre_on_both_axles
    assert 2 * cornering_stiffness(f / 2, vp.tyre_front) == pytest.approx(110e3, rel=1e-3)
    assert 2 * cornering_stiffness(r / 2, vp.tyre_rear) == pytest.approx(180e3, rel=1e-3)
    # Measured on the tyre law (mirrored pair, includes the shifts): within 0.3 %.
    assert axle_stiffness(vp.tyre_rear, r / 2) == pytest.approx(180e3, rel=3e-3)
