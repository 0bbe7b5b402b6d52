"""The friction-adaptive EKF (estimators.friction) and the model parts it adds: the saturating
axle law, the tyre utilisation, friction learnt only where the tyres work, the kinematic
envelope as a state constraint.

Measured on this commit, plant DLC records at 70 km/h (seed 0, default sensors), RMSE of vy
[m/s] (RMS of the true vy): on mu 0.3 (1.24) -- ekf 1.03, ekf_mu 0.23; on mu 1.0 (0.237) --
ekf 0.058, ekf_mu 0.060; on mu 1.0 with ay + N(0, 4^2) -- ekf 0.058, ekf_mu 0.059.
"""

import math

import casadi as ca
import numpy as np
import pytest

from estimators.ekf import EKF
from estimators.friction import FrictionEKF
from estimators.model import MU, AxleTyre, axle_force, single_track
from estimators.noise import load_noise
from tests.estimators.checks import check_adaptation, dlc70_noisy_ay
from vehicle.grids import dlc_scenario
from vehicle.simulate import simulate

SEDAN_FRONT = AxleTyre(cornering_stiffness_n_rad=9.0e4, peak_force_n=8.0e3, shape=1.3)


def _force(law: str, alphas: np.ndarray, axle: AxleTyre = SEDAN_FRONT) -> np.ndarray:
    a = ca.SX.sym("a")
    fn = ca.Function("f", [a], [axle_force(a, axle, 1.0, law)])
    return np.array([float(fn(v)) for v in alphas])


def test_saturating_law_is_the_magic_formula_to_its_peak_and_its_peak_beyond():
    alphas = np.radians(np.linspace(0.0, 40.0, 801))
    magic, sat = _force("magic", alphas), _force("saturating", alphas)
    c = SEDAN_FRONT.shape
    b = SEDAN_FRONT.cornering_stiffness_n_rad / (c * SEDAN_FRONT.peak_force_n)
    alpha_peak = math.tan(math.pi / (2 * c)) / b  # C atan(B alpha) = pi / 2
    below = alphas <= alpha_peak
    np.testing.assert_array_equal(sat[below], magic[below])
    np.testing.assert_allclose(sat[~below], SEDAN_FRONT.peak_force_n, rtol=1e-12)
    # The magic formula falls past its peak (its slope changes sign); the saturating law never.
    assert np.min(np.diff(magic)) < 0
    assert np.min(np.diff(sat)) >= 0
    # Odd in the slip angle, like the tyre.
    np.testing.assert_array_equal(_force("saturating", -alphas), -sat)


def test_utilisation_is_the_linear_force_demand_over_the_available_peak():
    model = single_track(friction_state=True, law="saturating")
    p = model.params
    delta = 0.01  # straight running, no vy or yaw rate: the front slip is the steer angle
    for mu in (1.0, 0.5, 0.3):
        x = np.zeros(model.n_x)
        x[0], x[MU] = 20.0, mu
        got = float(model.utilisation(x, [delta, 0.0]))
        want = p.front.cornering_stiffness_n_rad * delta / (mu * p.front.peak_force_n)
        assert got == pytest.approx(want, rel=1e-12)


@pytest.fixture(scope="module")
def dlc70():
    return simulate([dlc_scenario(70.0, mu, seed=0) for mu in (0.3, 1.0)], workers=1)


def _rmse(est, st):
    out = est.run(st)
    err = out["vy"].to_numpy() - st["true_vy"].to_numpy()
    return float(np.sqrt(np.mean(err**2))), out


def test_on_low_friction_the_friction_filter_beats_the_ekf_assuming_dry_road(dlc70):
    st = dlc70.stream(0)  # mu 0.3: sideslip beyond 10 deg, the EKF's model saturates late
    ekf, _ = _rmse(EKF(), st)
    ours, out = _rmse(FrictionEKF(), st)
    assert ours < 0.4 * ekf  # measured 0.22
    # Friction learnt where the tyres work (the plant's own utilisation from the truth).
    util = np.abs(np.gradient(st["true_vy"].to_numpy(), st["t"].to_numpy())
                  + st["true_yaw_rate"].to_numpy() * st["true_vx"].to_numpy()) / (0.3 * 9.81)
    high = util > 0.7
    assert high.sum() > 200
    mu_err = out["mu"].to_numpy()[high] - st["mu"].to_numpy()[high]
    assert np.sqrt(np.mean(mu_err**2)) < 0.2  # against 0.7 for the dry-road prior
    assert out["mu"].between(0.1, 1.3).all()


def test_on_a_dry_road_the_friction_filter_stays_near_the_ekf(dlc70):
    st = dlc70.stream(1)
    ekf, _ = _rmse(EKF(), st)
    ours, out = _rmse(FrictionEKF(), st)
    truth_rms = float(np.sqrt(np.mean(st["true_vy"] ** 2)))
    # Within 15 % of the EKF (measured +4 %), far below the truth's own size.
    assert ours < 1.15 * ekf < 0.5 * truth_rms


def test_nothing_is_learnt_where_the_tyres_do_not_work(dlc70):
    """In straight running and gentle steering the force does not depend on friction: the
    estimate keeps its prior, whatever the model's other errors."""
    st = dlc70.stream(0).iloc[:600]  # the run-in before the lane change, 3 s
    out = FrictionEKF(mu_nominal=0.9).run(st)
    np.testing.assert_allclose(out["mu"].to_numpy(), 0.9, atol=1e-9)


def test_the_estimate_stays_in_the_kinematic_envelope_under_heavy_ay_noise(dlc70):
    st = dlc70.stream(1).copy()
    rng = np.random.default_rng(4)
    st["ay"] = st["ay"] + rng.normal(0.0, 4.0, len(st))  # a research logger's vibration
    est = FrictionEKF()
    out = est.run(st)
    vx = np.abs(st["vx"].to_numpy())
    bound = 0.4 + math.tan(math.radians(20.0)) * vx
    assert np.all(np.abs(out["vy"].to_numpy()) <= bound + 1e-9)
    clean, _ = _rmse(FrictionEKF(), dlc70.stream(1))
    noisy = float(np.sqrt(np.mean((out["vy"] - st["true_vy"]) ** 2)))
    assert noisy < 1.5 * clean  # measured 0.99


@pytest.fixture(scope="module")
def dlc70_dry_seeds():
    return simulate([dlc_scenario(70.0, 1.0, seed=s) for s in (0, 1, 2)], workers=1)


def _told():
    """The parameters of the filter told the true ay noise (ay + N(0, 4^2) on the file's)."""
    n = load_noise("ekf")
    return {"measurement_std": (n.yaw_rate_std_rad_s, float(np.hypot(4.0, n.ay_std_m_s2)),
                                n.vx_std_m_s), "adaptive": False}


def _adaptive_over_told(cls, ds, i):
    """RMSE of the adaptive filter over that of the same filter told the true ay noise, on the
    plant's own record with ay + N(0, 4^2) (a research logger's vibration)."""
    st = dlc70_noisy_ay(ds.stream(i), seed=10 + i)
    return _rmse(cls(), st)[0] / _rmse(cls(**_told()), st)[0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_adaptive_noise_on_the_plants_dlc_is_near_the_filter_told_the_noise(dlc70_dry_seeds,
                                                                           seed):
    """Issue 18/23: adaptation must converge on the plant's data, not only the model's
    (measured 1.066 / 1.077 / 1.044; the bound is the issue's 1.15), over the record and after
    10 s alone (the adaptation has converged by then; measured 0.996 / 0.996 / 0.997), and follow
    the truth: RMSE within 0.35 x the truth's RMS (measured 0.272 / 0.283 / 0.275; a ratio alone
    cannot tell a wrong estimator, vy = 0 is 1.0 x itself told the noise; vy = 0 gives 1.0 x
    the truth's RMS, vy x 2 1.05, vy 0.5 s late 1.57 on seed 0)."""
    st = dlc70_noisy_ay(dlc70_dry_seeds.stream(seed), seed=10 + seed)
    check_adaptation(FrictionEKF, st, adaptive={}, told=_told(), told_factor=1.15, ratio=0.35,
                     converged_by_s=10.0)


@pytest.mark.xfail(strict=True, reason="known: the plain EKF's adaptation is 1.33x the filter "
                                       "told the true noise on this record (issue 18)")
def test_the_plain_ekf_adaptation_on_the_plants_dlc(dlc70_dry_seeds):
    assert _adaptive_over_told(EKF, dlc70_dry_seeds, 1) < 1.15
