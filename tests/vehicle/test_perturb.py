"""Per-run perturbations of the truth vehicle: validated, seeded, physically consistent."""

from __future__ import annotations

import numpy as np
import pytest

from vehicle.config import ConfigError
from vehicle.params import GRAVITY_M_S2, load_vehicle
from vehicle.perturb import Perturbation, PerturbationSpec, perturb, sample_perturbations
from vehicle.tyre import peak_friction, tyre_forces

SEDAN = load_vehicle("sedan_d")


def axle_stiffness(tyre, fz_wheel: float) -> float:
    """Linear axle cornering stiffness (N/rad) on the tyre law: slope of a mirrored pair."""
    a = 1e-4
    fy = [sum(tyre_forces(0.0, s * a, fz_wheel, 1.0, tyre, side)[1] for side in (-1.0, 1.0))
          for s in (1.0, -1.0)]
    return -(fy[0] - fy[1]) / (2 * a)


def slope_at_shifted_zero(tyre, fz: float) -> float:
    """|dFy/dalpha| of one right tyre where the shifted slip alpha* + SHy is zero: the Magic
    Formula's Kya exactly (the combined-slip weight is 1 at kappa = 0)."""
    dfz = fz / tyre.fnomin_n - 1.0
    a0, h = -(tyre.phy1 + tyre.phy2 * dfz), 1e-5
    fy = [tyre_forces(0.0, np.arctan(a0 + s * h), fz, 1.0, tyre, 1.0)[1] for s in (1.0, -1.0)]
    return -(fy[0] - fy[1]) / (2 * h)


def test_nominal_is_the_vehicle_itself():
    assert perturb(SEDAN, Perturbation()) is SEDAN


@pytest.mark.parametrize("name", ["sedan_d", "sports_rwd"])
def test_stiffness_plus_20_percent_raises_axle_stiffness_20_percent(name):
    vp = load_vehicle(name)
    hot = perturb(vp, Perturbation(cornering_stiffness_scale=1.2))
    for tyre0, tyre1, fz_axle in zip(vp.axle_tyres, hot.axle_tyres, vp.static_axle_load_n,
                                     strict=True):
        fz = fz_axle / 2
        assert slope_at_shifted_zero(tyre1, fz) / slope_at_shifted_zero(tyre0, fz) == (
            pytest.approx(1.2, rel=1e-6))
        # The axle's slope at alpha = 0 (a mirrored pair) also holds the shifts' O((B SHy)^2)
        # term, which grows with B: measured 1.1985 on the sports car's rear axle.
        k0, k1 = axle_stiffness(tyre0, fz), axle_stiffness(tyre1, fz)
        assert k1 / k0 == pytest.approx(1.2, rel=2e-3)
    # Peak friction untouched by the stiffness factor.
    assert peak_friction(4000.0, hot.tyre_front)[1] == pytest.approx(
        peak_friction(4000.0, vp.tyre_front)[1], rel=1e-12)


def test_wear_scales_peak_friction_not_stiffness():
    worn = perturb(SEDAN, Perturbation(friction_scale=0.8))
    for fz in (1000.0, 4000.0, 7000.0):
        mx0, my0 = peak_friction(fz, SEDAN.tyre)
        mx1, my1 = peak_friction(fz, worn.tyre)
        assert (mx1 / mx0, my1 / my0) == pytest.approx((0.8, 0.8), rel=1e-12)
    assert axle_stiffness(worn.tyre, 4000.0) == pytest.approx(axle_stiffness(SEDAN.tyre, 4000.0),
                                                              rel=1e-3)


def test_payload_over_the_rear_axle_loads_only_the_rear_axle():
    mp = 200.0
    p = perturb(SEDAN, Perturbation(payload_kg=mp, payload_x_m=-SEDAN.cog_to_rear_axle_m))
    f0, r0 = SEDAN.static_axle_load_n
    f1, r1 = p.static_axle_load_n
    assert p.mass_kg == SEDAN.mass_kg + mp
    assert p.sprung_mass_kg == SEDAN.sprung_mass_kg + mp
    assert f1 == pytest.approx(f0, rel=1e-12)
    assert r1 == pytest.approx(r0 + mp * GRAVITY_M_S2, rel=1e-12)
    assert p.wheelbase_m == pytest.approx(SEDAN.wheelbase_m, rel=1e-12)


def test_payload_yaw_inertia_parallel_axis():
    at_cog = perturb(SEDAN, Perturbation(payload_kg=150.0, payload_x_m=0.0))
    assert at_cog.yaw_inertia_kgm2 == SEDAN.yaw_inertia_kgm2  # a point mass at the CoG
    assert at_cog.cog_to_front_axle_m == SEDAN.cog_to_front_axle_m
    mp, x = 150.0, 1.0
    p = perturb(SEDAN, Perturbation(payload_kg=mp, payload_x_m=x))
    # About the new CoG: the two-mass system's reduced-mass term m0 mp / (m0 + mp) x^2.
    m0 = SEDAN.mass_kg
    assert p.yaw_inertia_kgm2 == pytest.approx(SEDAN.yaw_inertia_kgm2 + m0 * mp / (m0 + mp) * x**2,
                                               rel=1e-12)
    # The CoG moved forward by mp x / m.
    assert SEDAN.cog_to_front_axle_m - p.cog_to_front_axle_m == pytest.approx(mp * x / (m0 + mp))


def test_bad_perturbations_name_the_field():
    with pytest.raises(ConfigError, match=r"payload_kg: expected >= 0"):
        Perturbation(payload_kg=-5.0)
    with pytest.raises(ConfigError, match=r"cornering_stiffness_scale: expected >= 0.5"):
        Perturbation(cornering_stiffness_scale=0.1)
    with pytest.raises(ConfigError, match=r"friction_scale: expected"):
        Perturbation(friction_scale=float("nan"))
    with pytest.raises(ConfigError, match=r"payload_x_m: expected a payload that keeps the CoG"):
        perturb(SEDAN, Perturbation(payload_kg=2000.0, payload_x_m=-8.0))


def test_sampler_statistics_and_seed():
    n = 4000
    spec = PerturbationSpec()
    draws = sample_perturbations(n, seed=7, spec=spec)
    assert draws == sample_perturbations(n, seed=7, spec=spec)
    assert draws != sample_perturbations(n, seed=8, spec=spec)
    cols = {f: np.array([getattr(d, f) for d in draws]) for f in
            ("payload_kg", "payload_x_m", "cornering_stiffness_scale", "friction_scale")}
    ranges = {"payload_kg": (0.0, spec.payload_max_kg),
              "payload_x_m": (-spec.payload_x_range_m, spec.payload_x_range_m),
              "cornering_stiffness_scale": (0.8, 1.2),
              "friction_scale": (spec.friction_scale_min, 1.0)}
    for name, (lo, hi) in ranges.items():
        x = cols[name]
        assert lo <= x.min() and x.max() <= hi, name
        # Uniform on [lo, hi]: mean (lo + hi) / 2 within 4 standard errors, variance
        # (hi - lo)^2 / 12 within 5 %, and it fills the range.
        sd = (hi - lo) / np.sqrt(12)
        assert abs(x.mean() - (lo + hi) / 2) < 4 * sd / np.sqrt(n), name
        assert x.var() == pytest.approx(sd**2, rel=0.05), name
        assert x.min() < lo + 0.01 * (hi - lo) and x.max() > hi - 0.01 * (hi - lo), name
    # Independent draws: no correlation between the fields beyond sampling noise.
    corr = np.corrcoef(np.vstack(list(cols.values())))
    assert np.abs(corr[np.triu_indices(4, 1)]).max() < 4 / np.sqrt(n)
    for d in draws[:50]:  # every draw gives a valid truth vehicle
        perturb(SEDAN, d)


def test_sampler_rejects_bad_arguments():
    with pytest.raises(ValueError, match="seed"):
        sample_perturbations(3, seed=-1)
    with pytest.raises(ValueError, match="n: expected"):
        sample_perturbations(-1, seed=0)


def test_per_run_truth_vehicles_in_one_simulation():
    """A nominal and a +20 % stiffness run simulated together: the nominal run is bit for bit
    the one simulated alone, and the stiffer tyres raise the understeering car's yaw gain."""
    import pandas as pd

    from vehicle.manoeuvres import Scenario
    from vehicle.simulate import simulate

    s = Scenario(manoeuvre="jturn", speed_kmh=80.0, mu=1.0, steering_wheel_angle_deg=20.0,
                 duration_s=6.0, seed=5)
    stiff = perturb(SEDAN, Perturbation(cornering_stiffness_scale=1.2))
    both = simulate([s, s], vehicle=[SEDAN, stiff], workers=1)
    alone = simulate([s], vehicle=SEDAN, workers=1)
    pd.testing.assert_frame_equal(both.stream(0).drop(columns="run_id"),
                                  alone.stream(0).drop(columns="run_id"), check_exact=True)
    r0 = both.stream(0)["true_yaw_rate"].iloc[-200:].mean()
    r1 = both.stream(1)["true_yaw_rate"].iloc[-200:].mean()
    assert r1 > 1.01 * r0 > 0
    with pytest.raises(ValueError, match="one VehicleParams per scenario"):
        simulate([s, s], vehicle=[SEDAN], workers=1)
