"""Standstill, launch, stop and reverse (issue 9, item 2).

A car that stands for 60 s with an idle accelerometer (ay offset 0.2 m/s^2, noise 4 m/s^2,
peaks clipped at 15 m/s^2, vx wandering within +-0.013 m/s, the steering wheel turned 0.3 rad)
and then launches to 15 m/s while steering (see ``robust_streams.rest_then_launch``; truth from
the estimators' own model, so every error is the estimator's).

Measured on this commit (``PYTHONPATH=. python /tmp/...`` equivalent: the loop below), RMSE
of vy while driving [m/s], RMS of the true vy 0.114 m/s: ekf 0.0054, ukf 0.0052, luenberger
0.029, sliding_mode 0.029; max |vy| at rest 0.0 for every estimator; kinematic drifts by
~3 m/s while driving (the unestimated 0.2 m/s^2 offset), as it should.

At rest the true vy is 0, so an estimator that says vy = 0 is right there: the rest bound alone
cannot tell a wrong estimator (issue 23). Each test therefore also checks the recovery: from
2 s after the drive-off on, the RMSE is within :data:`RECOVERY_RATIO` of the truth's RMS there
(0.122 m/s; ``checks.check_recovers_after_rest``). Measured (launch / reverse): ekf 0.0056 /
0.0052, ukf 0.0057 / 0.0054, luenberger 0.257 / 0.257, sliding_mode 0.255 / 0.254; on the meta
test's shorter stream (10 s rest) vy = 0 gives 1.0, vy x 2 1.0, vy 0.5 s late 1.12 (ekf).
"""

import numpy as np
import pytest

import estimators
from tests.estimators.checks import check_recovers_after_rest
from tests.estimators.robust_streams import VEHICLE, rest_then_launch

# Bounds on the RMSE while driving [m/s]: about 2 x measured; the observers' linear model
# (straight-running Jacobian) has model error on this drive's 0.33 rad/s circling.
DRIVE_RMSE_BOUND = {"ekf": 0.012, "ukf": 0.012, "luenberger": 0.06, "sliding_mode": 0.06}
REST_BOUND_M_S = 0.1
#: Bound on RMSE / RMS(true vy) from 2 s after the drive-off (measured above: about 10 x for
#: the filters, 1.35 x for the observers' model error).
RECOVERY_RATIO = {"ekf": 0.05, "ukf": 0.05, "luenberger": 0.35, "sliding_mode": 0.35}


def _make(name):
    return estimators.make(name) if name == "kinematic" else estimators.make(name,
                                                                             vehicle=VEHICLE)


@pytest.fixture(scope="module")
def launch():
    return rest_then_launch(seed=0)


@pytest.mark.parametrize("name", [*DRIVE_RMSE_BOUND, "kinematic"])
def test_rest_holds_vy_then_tracks_the_launch(launch, name):
    out = _make(name).run(launch)
    vy = out["vy"].to_numpy()
    assert np.all(np.isfinite(out.to_numpy()))
    rest = launch["t"].to_numpy() < 60.0
    assert np.abs(vy[rest]).max() <= REST_BOUND_M_S
    err = vy - launch["true_vy"].to_numpy()
    first = (~rest) & (launch["t"].to_numpy() < 61.0)
    # Continuous through the launch: no jump when the car starts to move (the kinematic
    # integrator drifts at the 0.2 m/s^2 offset from there on: at most 0.2 m/s after 1 s).
    assert np.abs(err[first]).max() < (0.25 if name == "kinematic" else 0.05)
    if name in DRIVE_RMSE_BOUND:
        rmse = float(np.sqrt(np.mean(err[~rest] ** 2)))
        assert rmse < DRIVE_RMSE_BOUND[name]
        check_recovers_after_rest(lambda: _make(name), launch, 60.0, RECOVERY_RATIO[name],
                                  rest_bound_m_s=REST_BOUND_M_S)


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_filters_learn_the_ay_offset_at_rest(launch, name):
    from estimators.model import State

    est = _make(name)
    est.run(launch.loc[launch["t"] < 60.0])
    # 60 s of 4 m/s^2 noise: the mean is known to 4 / sqrt(12000) x (correlation) ~ 0.05.
    assert est.x_[State.AY_BIAS] == pytest.approx(0.2, abs=0.1)
    assert est.motion_.value == "rest"


@pytest.mark.parametrize("name", [*DRIVE_RMSE_BOUND, "kinematic"])
def test_reverse_is_gated_and_forward_driving_resumes(name):
    st = rest_then_launch(seed=1, rest_s=30.0, reverse=True)
    out = _make(name).run(st)
    vy = out["vy"].to_numpy()
    t = st["t"].to_numpy()
    backing = st["true_vx"].to_numpy() < -0.5
    assert backing.sum() > 500  # the stream really reverses
    assert np.abs(vy[t < 30.0]).max() <= REST_BOUND_M_S
    if name in DRIVE_RMSE_BOUND:
        err = vy[t >= 30.0] - st["true_vy"].to_numpy()[t >= 30.0]
        assert float(np.sqrt(np.mean(err**2))) < DRIVE_RMSE_BOUND[name]
        check_recovers_after_rest(lambda: _make(name), st, 30.0, RECOVERY_RATIO[name],
                                  rest_bound_m_s=REST_BOUND_M_S)


@pytest.mark.parametrize("name", list(DRIVE_RMSE_BOUND))
def test_stop_pulls_vy_to_zero_without_a_jump(name):
    from tests.estimators.robust_streams import DT, drive

    t = np.arange(0.0, 20.0, DT)
    target = np.where(t < 10.0, np.minimum(2.0 * t, 12.0), np.maximum(12.0 - 3.0 * (t - 10.0),
                                                                         0.0))
    swa = 0.8 * np.sin(2 * np.pi * 0.3 * t)
    truth = drive(t, target, swa)
    rng = np.random.default_rng(2)
    n = len(t)
    st = {"t": t, "steering_wheel_angle": swa, "ax": truth["ax"],
          "ay": truth["ay"] + 0.1 * rng.standard_normal(n),
          "yaw_rate": truth["yaw_rate"] + 0.003 * rng.standard_normal(n),
          "vx": truth["vx"] + 0.02 * rng.standard_normal(n)}
    import pandas as pd

    out = _make(name).run(pd.DataFrame(st))
    vy = out["vy"].to_numpy()
    stopped = t > 15.0  # stopped since t = 14 s
    assert np.abs(vy[stopped]).max() < 0.01
    assert np.abs(np.diff(vy)).max() < 0.05  # continuous through the stop
