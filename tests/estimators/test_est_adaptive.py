"""Adaptive measurement noise (issue 9, item 5).

A 30 s drive (``robust_streams.weaving``, truth from the estimators' own model) whose
accelerometer noise is 4 m/s^2 while the filter's prior says 0.04 m/s^2. The adaptive filter
must come within 1.2 x of the RMSE of the same filter handed the true R (adaptation off), and
recover that noise level; the same filter with the wrong R and no adaptation is the control
(it is 1.4-8x worse, so the test can fail).

Measured on this commit with the shipped tunings (RMSE of vy, m/s; adaptive / true R / wrong R
fixed): ekf 0.0038 / 0.0037 / 0.031, ukf 0.0038 / 0.0037 / 0.031, linear_kf 0.0481 / 0.0481 /
0.0685; adapted ay std 3.90 m/s^2 (``seed=0`` of the stream; the test uses ``seed=3``).
"""

import numpy as np
import pytest

import estimators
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
    adaptive = estimators.make(name, vehicle=VEHICLE, measurement_std=PRIOR)
    told = estimators.make(name, vehicle=VEHICLE, measurement_std=TRUE, adaptive=False)
    wrong = estimators.make(name, vehicle=VEHICLE, measurement_std=PRIOR, adaptive=False)
    r_adaptive, r_told, r_wrong = (_rmse(e, noisy) for e in (adaptive, told, wrong))
    assert r_adaptive <= 1.2 * r_told
    # The prior really is wrong (the linear KF's error is mostly its linear model's, so the
    # wrong R costs it less than the nonlinear filters).
    assert r_wrong > 1.3 * r_told
    assert adaptive.r_std_[1] == pytest.approx(4.0, rel=0.15)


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
