"""IMU offsets are estimated, not ignored (issue 9, item 4).

A 40 s drive (``robust_streams.weaving``, truth from the estimators' own model) on which, from
t = 10 s, ay reads 0.3 m/s^2 high (a 1.75 deg road bank: g sin(1.75 deg) = 0.30 m/s^2) and the
yaw rate 0.005 rad/s (0.29 deg/s) high. Each model-based estimator's offset states must
converge to the step and its vy error after the step must stay at the level before it.

Measured on this commit (offset estimates at t = 40 s, yaw rate [rad/s] / ay [m/s^2]; RMSE of
vy before the step / over the last 10 s [m/s]): ekf 0.0050 / 0.314 / 0.0020 / 0.0025, ukf
0.0051 / 0.316 / 0.0021 / 0.0026, luenberger 0.0062 / 0.312 / 0.047 / 0.056, sliding_mode
0.0059 / 0.318 / 0.045 / 0.054, linear_kf 0.0084 / 0.208 / 0.042 / 0.049: on this circling
drive (yaw rate up to ~0.4 rad/s) the linear model's own error goes partly into its offsets,
so for linear_kf only the direction and most of the step are required.
"""

import numpy as np
import pytest

import estimators
from estimators.model import State
from estimators.observers import AY_BIAS, R_BIAS
from tests.estimators.robust_streams import VEHICLE, weaving

STEP = {"ay_offset_m_s2": 0.3, "yaw_rate_offset_rad_s": 0.005}
# (yaw-rate offset [rad/s], ay offset [m/s^2]) tolerances at the end; the observers' slow
# offset poles (5 s) and linear model leave them less exact than the filters.
TOLERANCE = {"ekf": (0.002, 0.06), "ukf": (0.002, 0.06), "luenberger": (0.003, 0.1),
             "sliding_mode": (0.003, 0.1)}


@pytest.fixture(scope="module")
def banked():
    return weaving(seed=5, duration_s=40.0, offset_from_s=10.0, **STEP)


def _offsets(est):
    x = est.x_
    if len(x) == len(State):
        return x[State.YAW_RATE_BIAS], x[State.AY_BIAS]
    return x[R_BIAS], x[AY_BIAS]


@pytest.mark.parametrize("name", list(TOLERANCE))
def test_offset_step_is_estimated(banked, name):
    est = estimators.make(name, vehicle=VEHICLE)
    out = est.run(banked)
    b_r, b_ay = _offsets(est)
    tol_r, tol_ay = TOLERANCE[name]
    assert b_r == pytest.approx(STEP["yaw_rate_offset_rad_s"], abs=tol_r)
    assert b_ay == pytest.approx(STEP["ay_offset_m_s2"], abs=tol_ay)
    err = out["vy"].to_numpy() - banked["true_vy"].to_numpy()
    t = banked["t"].to_numpy()
    before = np.sqrt(np.mean(err[(t > 5.0) & (t < 10.0)] ** 2))
    after = np.sqrt(np.mean(err[t > 30.0] ** 2))
    assert after < 2.0 * before + 0.005


def test_linear_kf_moves_its_offsets_towards_the_step(banked):
    est = estimators.make("linear_kf", vehicle=VEHICLE)
    est.run(banked)
    b_r, b_ay = _offsets(est)
    assert 0.5 * STEP["yaw_rate_offset_rad_s"] < b_r < 2.0 * STEP["yaw_rate_offset_rad_s"]
    assert 0.5 * STEP["ay_offset_m_s2"] < b_ay < 1.5 * STEP["ay_offset_m_s2"]


def test_filter_offsets_start_at_zero_without_offsets():
    """The control: on the same drive without offsets the estimates stay near zero."""
    est = estimators.make("ekf", vehicle=VEHICLE)
    est.run(weaving(seed=5, duration_s=20.0))
    b_r, b_ay = _offsets(est)
    assert abs(b_r) < 0.002 and abs(b_ay) < 0.06
