"""Adaptive measurement noise (issue 9, item 5).

A 30 s drive (``robust_streams.weaving``, truth from the estimators' own model) whose
accelerometer noise is 4 m/s^2 while the filter's prior says 0.04 m/s^2. The adaptive filter
must come within 1.2 x of the RMSE of the same filter handed the true R (adaptation off), and
recover that noise level; the same filter with the wrong R and no adaptation is the control
(it is 1.4-8x worse, so the test can fail).

Measured on this commit with the shipped tunings (RMSE of vy, m/s; adaptive / true R / wrong R
fixed): ekf 0.0038 / 0.0037 / 0.031, ukf 0.0038 / 0.0037 / 0.031, linear_kf 0.0481 / 0.0481 /
0.0685; adapted ay std 3.90 m/s^2 (``seed=0`` of the stream; the test uses ``seed=3``).

Issue 23: the ratio to the filter told the noise cannot tell a wrong estimator (vy = 0 is 1.0 x
itself told the noise), so the adaptive filter must also follow the truth, RMSE within 0.5 x
the truth's RMS (0.300 m/s), and the ratio must hold after 10 s alone (the adaptation has
converged by then). Measured on the test's stream (``seed=3``; RMSE / RMS of the truth,
adaptive / told, the same after 10 s, wrong R / told): ekf 0.0084, 1.118, 1.080, 6.1; ukf
0.0086, 1.111, 1.073, 6.1; linear_kf 0.164, 1.002, 1.002, 1.50. vy = 0 gives 1.0 x the
truth's RMS, vy x 2 1.0, vy 0.5 s late 0.97 (ekf).
"""

import functools

import numpy as np
import pytest

import estimators
from tests.estimators.checks import check_adaptation
from tests.estimators.robust_streams import VEHICLE, weaving

PRIOR = (0.003, 0.04, 0.02)  # yaw rate [rad/s], ay [m/s^2], vx [m/s]
TRUE = (0.003, 4.0, 0.02)


@pytest.fixture(scope="module")
def noisy():
    return weaving(seed=3, ay_std_m_s2=4.0)


def _rmse(est, stream):
    out = est.run(stream)
    assert np.all(np.isfinite(out.to_numpy()))
    return float(np.sqrt(np.mean((out["vy"].to_numpy() - stream["true_vy"].to_numpy()) ** 2)))


@pytest.mark.parametrize("name", ["ekf", "ukf", "linear_kf"])
def test_adaptive_r_matches_the_filter_given_the_true_r(noisy, name):
    # Within 1.2 x the filter told the true R, over the stream and after 10 s; the prior
    # really is wrong (the linear KF's error is mostly its linear model's, so the wrong R costs
    # it less than the nonlinear filters): wrong R > 1.3 x told.
    res = check_adaptation(functools.partial(estimators.make, name, vehicle=VEHICLE), noisy,
                           adaptive={"measurement_std": PRIOR},
                           told={"measurement_std": TRUE, "adaptive": False}, told_factor=1.2,
                           ratio=0.5, wrong={"measurement_std": PRIOR, "adaptive": False},
                           wrong_factor=1.3, converged_by_s=10.0)
    assert res["adaptive_est"].r_std_[1] == pytest.approx(4.0, rel=0.15)


@pytest.mark.parametrize("name", ["ekf", "linear_kf"])
def test_adapted_r_stays_within_its_bounds(name):
    """Noise beyond the file's upper bound (8 m/s^2) is capped there; the output stays finite."""
    stream = weaving(seed=4, duration_s=10.0, ay_std_m_s2=30.0)
    est = estimators.make(name, vehicle=VEHICLE)
    out = est.run(stream)
    assert np.all(np.isfinite(out.to_numpy()))
    from estimators.noise import load_noise

    lo, hi = load_noise("default").std_bounds
    assert np.all(est.r_std_ <= np.asarray(hi) * (1 + 1e-9))
    assert np.all(est.r_std_ >= np.asarray(lo) * (1 - 1e-9))
    # Pressed against the cap (the guard drops |ay| beyond the friction limit, so what is left
    # has less than 30 m/s^2 spread, but still far more than 8).
    assert 0.95 * hi[1] <= est.r_std_[1] <= hi[1]
