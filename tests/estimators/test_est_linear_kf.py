"""The linear_kf baseline: its model is the exact discretisation of the shared model's
linearisation, its step is the Kalman filter's, and the nonlinear filters are at least as
accurate on the reference DLC (issue 9, item 6)."""

import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter

import estimators
from estimators.linear_kf import LinearKF, expm_scaled
from estimators.model import N_X, Input, State, single_track

MODEL = single_track("sedan_d_oracle")
LATERAL = [State.VY, State.YAW_RATE, State.YAW_RATE_BIAS, State.AY_BIAS]
PLAIN = (np.full(3, 1e30), np.zeros(3), np.zeros(3), np.full(3, 1e30))  # no gate, R fixed


def test_scaled_exponential_matches_scipy():
    import casadi as ca

    rng = np.random.default_rng(0)
    m = rng.normal(size=(5, 5)) * 0.8
    ours = np.asarray(ca.Function("e", [], [expm_scaled(ca.SX(m))])()["o0"])
    np.testing.assert_allclose(ours, scipy.linalg.expm(m), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("speed", [1.0, 12.0, 30.0])
def test_model_is_the_exact_discretisation_of_the_linearisation(speed):
    fd, h = LinearKF.linear_model(MODEL)
    a, b, c, d = MODEL.lateral_linearisation(speed, with_bias=True)
    dt = 0.005
    aug = np.zeros((5, 5))
    aug[:4, :4], aug[:4, 4] = a * dt, b.ravel() * dt
    e = scipy.linalg.expm(aug)
    x = np.zeros(N_X)
    x[State.VX], x[LATERAL] = speed, (0.2, 0.1, 0.01, 0.3)
    u = np.array([0.02, 0.5, speed])
    nxt = np.asarray(fd(x, u, dt)).ravel()
    np.testing.assert_allclose(nxt[LATERAL], e[:4, :4] @ x[LATERAL] + e[:4, 4] * u[0],
                               rtol=1e-10, atol=1e-12)
    assert nxt[State.VX] == pytest.approx(speed + dt * u[Input.AX])
    y = np.asarray(h(x, u)).ravel()
    np.testing.assert_allclose(y[:2], c @ x[LATERAL] + d.ravel() * u[0], rtol=1e-10)


def test_step_is_filterpys_kalman_filter_at_constant_speed():
    fd, h = LinearKF.linear_model(MODEL)
    step = LinearKF(vehicle="sedan_d_oracle").step_function(fd, h)
    dt, speed = 0.005, 15.0
    # The same linear model as matrices, for filterpy.
    x0 = np.zeros(N_X)
    x0[State.VX] = speed
    eye = np.eye(N_X)
    cols = [np.asarray(fd(eye[i], np.array([0.0, 0.0, speed]), dt)).ravel() for i in range(N_X)]
    phi = np.column_stack(cols)
    gamma = np.asarray(fd(np.zeros(N_X), np.array([1.0, 0.0, speed]), dt)).ravel()
    big_h = np.column_stack([np.asarray(h(eye[i], np.array([0.0, 0.0, speed]))).ravel()
                             for i in range(N_X)])
    big_d = np.asarray(h(np.zeros(N_X), np.array([1.0, 0.0, speed]))).ravel()
    q = np.array([0.01, 0.01, 0.005, 1e-6, 1e-3])
    r = np.array([0.003, 0.1, 0.02]) ** 2
    kf = KalmanFilter(dim_x=N_X, dim_z=3, dim_u=1)
    kf.F, kf.B, kf.H, kf.Q, kf.R = phi, gamma[:, None], big_h, np.diag(q) * dt, np.diag(r)
    kf.x, kf.P = x0.copy(), np.diag([0.1, 0.5, 0.05, 1e-4, 0.09])
    x, p = kf.x.copy(), kf.P.copy()
    rng = np.random.default_rng(1)
    for k in range(300):
        d_prev, d_now = 0.03 * np.sin(0.02 * k), 0.03 * np.sin(0.02 * (k + 1))
        z = np.array([0.1 * np.sin(0.02 * k), 1.0 * np.sin(0.02 * k), speed])
        z = z + rng.normal(0, 0.01, 3)
        out = step(x, p, [d_prev, 0.0, speed], [d_now, 0.0, speed], dt, z, np.ones(3),
                   q, r, *PLAIN)
        x, p = np.asarray(out[0]).ravel(), np.asarray(out[1])
        kf.predict(u=np.array([d_prev]))
        kf.update(z - big_d * d_now)
    np.testing.assert_allclose(x, kf.x, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(p, kf.P, rtol=1e-7, atol=1e-12)


@pytest.fixture(scope="module")
def dlc_70kmh(reference_dlc):
    """The 70 km/h DLC on the reference grid's four frictions (mu 1 from ``reference_dlc``)."""
    from vehicle.grids import dlc_scenario
    from vehicle.simulate import simulate

    low = simulate([dlc_scenario(70.0, mu, seed=0) for mu in (0.3, 0.5, 0.85)], workers=2)
    return [low.stream(i) for i in range(3)] + [reference_dlc.stream(2)]


def _rmse(stream, name):
    out = estimators.make(name).run(stream)
    return float(np.sqrt(np.mean((out["vy"].to_numpy() - stream["true_vy"].to_numpy()) ** 2)))


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_nonlinear_filters_at_least_as_accurate_as_linear_kf_at_70kmh(dlc_70kmh, name):
    """Mean RMSE over mu 0.3 / 0.5 / 0.85 / 1.0 at 70 km/h, each filter with its shipped tuning.

    Measured on this commit (m/s): ekf 1.078 / 0.836 / 0.061 / 0.056 (mean 0.508),
    linear_kf 1.049 / 1.035 / 0.067 / 0.056 (mean 0.551). On mu 0.3 and 0.5 the DLC at 70 km/h
    is beyond the car's grip and every estimator is far off; the nonlinear tyre wins clearly on
    mu 0.5 and loses by 3 % on mu 0.3. Over the whole 12-cell reference grid: ekf 0.183,
    linear_kf 0.199 m/s.
    """
    ours = np.mean([_rmse(st, name) for st in dlc_70kmh])
    base = np.mean([_rmse(st, "linear_kf") for st in dlc_70kmh])
    assert ours <= base
