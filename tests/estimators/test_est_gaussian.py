"""EKF and UKF: agreement with filterpy, with a linear Kalman filter, and covariance hygiene."""

import casadi as ca
import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter, UnscentedKalmanFilter

from estimators.ekf import EKF
from estimators.model import single_track
from estimators.ukf import UKF

DT = 0.005
Q = np.array([0.02, 0.05, 0.02])
R = np.array([0.01, 0.3, 0.02]) ** 2
# The full model has two offset states more (random walks).
Q5 = np.array([0.02, 0.05, 0.02, 1e-6, 1e-4])
X0 = np.array([14.0, 0.0, 0.0, 0.0, 0.0])
P0 = np.diag([1.0, 1.0, 0.01, 1e-4, 0.01])
# Gate off, R fixed: the plain Kalman filter the references implement.
PLAIN = (np.full(3, 1e30), np.zeros(3), np.zeros(3), np.full(3, 1e30))


def _linear_model():
    a = np.array([[0.0, 0.0, 0.0], [0.0, -8.0, -14.0], [0.0, 0.4, -9.0]])
    b = np.array([[0.0, 1.0], [60.0, 0.0], [48.0, 0.0]])
    c = np.array([[0.0, 0.0, 1.0], [0.0, -8.0, 0.6], [1.0, 0.0, 0.0]])
    d = np.array([[0.0, 0.0], [60.0, 0.0], [0.0, 0.0]])
    x, u, dt = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("dt")
    phi = np.eye(3) + DT * a  # exact for the test: the KF below uses the same matrices
    fd = ca.Function("fd", [x, u, dt], [ca.DM(phi) @ x + DT * ca.DM(b) @ u])
    h = ca.Function("h", [x, u], [ca.DM(c) @ x + ca.DM(d) @ u])
    return fd, h, phi, DT * b, c, d


def _inputs(k):
    return np.array([0.03 * np.sin(0.02 * k), 0.2])


def _measure(k, rng):
    return np.array([0.1 * np.sin(0.02 * k), 1.0 * np.cos(0.02 * k), 14.0]) + rng.normal(0, 0.01, 3)


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_equal_to_a_linear_kalman_filter_on_a_linear_model(cls):
    fd, h, phi, gamma, c, d = _linear_model()
    step = cls().step_function(fd, h)
    kf = KalmanFilter(dim_x=3, dim_z=3, dim_u=2)
    kf.F, kf.B, kf.H, kf.Q, kf.R = phi, gamma, c, np.diag(Q) * DT, np.diag(R)
    kf.x = np.array([14.0, 0.0, 0.0])
    kf.P = np.diag([1.0, 1.0, 0.01])
    x, p = kf.x.copy(), kf.P.copy()
    rng = np.random.default_rng(0)
    for k in range(200):
        u_prev, u = _inputs(k), _inputs(k + 1)
        z = _measure(k, rng)
        mask = np.array([1.0, 0.0 if k % 7 == 0 else 1.0, 1.0])  # some ay dropouts
        out = step(x, p, u_prev, u, DT, z, mask, Q, R, *PLAIN)
        x, p = np.asarray(out[0]).ravel(), np.asarray(out[1])
        kf.predict(u=u_prev)
        keep = mask > 0
        kf.H, kf.R = c[keep], np.diag(R[keep])
        kf.dim_z = int(keep.sum())
        kf.update(z[keep] - (d @ u)[keep])
    np.testing.assert_allclose(x, kf.x, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(p, kf.P, rtol=1e-8, atol=1e-12)


def _stream_steps(n=150):
    rng = np.random.default_rng(1)
    for k in range(n):
        swa = 0.8 * np.sin(2 * np.pi * 0.4 * k * DT)
        u = np.array([swa / 16.0, 0.1])
        z = np.array([0.15 * np.sin(2 * np.pi * 0.4 * k * DT - 0.3), 3.0 * np.sin(
            2 * np.pi * 0.4 * k * DT - 0.3), 14.0]) + rng.normal(0, 0.01, 3)
        yield u, z


def test_ekf_matches_filterpy_extended_kalman_filter():
    model = single_track("sedan_d_oracle")
    ours = EKF()
    step = ours.step_function(model.discrete, model.h)
    ref = ExtendedKalmanFilter(dim_x=5, dim_z=3)
    ref.x = X0.copy()
    ref.P = P0.copy()
    ref.R = np.diag(R)
    x, p = ref.x.copy(), ref.P.copy()
    u_prev = np.zeros(2)
    for u, z in _stream_steps():
        out = step(x, p, u_prev, u, DT, z, np.ones(3), Q5, R, *PLAIN)
        x, p = np.asarray(out[0]).ravel(), np.asarray(out[1])
        x_next, f_jac = (np.asarray(m) for m in model.discrete_jac(ref.x, u_prev, DT))
        ref.F, ref.Q = f_jac, np.diag(Q5) * DT
        ref.predict()  # covariance F P F' + Q; the state is overwritten with the nonlinear one
        ref.x = x_next.ravel()

        def hx(s, u=u):
            return np.asarray(model.h(s, u)).ravel()

        def hjac(s, u=u):
            return np.asarray(model.h_jac(s, u)[1])

        ref.update(z, hjac, hx)
        ref.x = np.asarray(ref.x).ravel()
        u_prev = u
    # filterpy uses the Joseph form, we use P - K S K': equal in exact arithmetic.
    np.testing.assert_allclose(x, ref.x, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(p, ref.P, rtol=1e-6, atol=1e-12)


def test_ukf_matches_filterpy_unscented_kalman_filter():
    model = single_track("sedan_d_oracle")
    ours = UKF()
    step = ours.step_function(model.discrete, model.h)
    state = {"u_prev": np.zeros(2), "u": np.zeros(2)}

    def fx(s, dt):
        return np.asarray(model.discrete(s, state["u_prev"], dt)).ravel()

    def hx(s):
        return np.asarray(model.h(s, state["u"])).ravel()

    ref = UnscentedKalmanFilter(5, 3, DT, hx, fx, ours.sigma_points())
    ref.x = X0.copy()
    ref.P = P0.copy()
    ref.Q, ref.R = np.diag(Q5) * DT, np.diag(R)
    x, p = ref.x.copy(), ref.P.copy()
    for u, z in _stream_steps():
        out = step(x, p, state["u_prev"], u, DT, z, np.ones(3), Q5, R, *PLAIN)
        x, p = np.asarray(out[0]).ravel(), np.asarray(out[1])
        state["u"] = u
        ref.predict()
        # Our UKF redraws the sigma points from the prior for the update; so does this one.
        ref.sigmas_f = ref.points_fn.sigma_points(ref.x, ref.P)
        ref.update(z)
        state["u_prev"] = u
    np.testing.assert_allclose(x, ref.x, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(p, ref.P, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_covariance_symmetric_pd_and_nis_exposed(cls, nominal):
    est = cls().reset()
    nis = []
    for k, rec in enumerate(nominal.to_dict("records")):
        est.step(rec)
        if k == 0:  # the first sample initialises the state
            continue
        p = est.P_
        np.testing.assert_array_equal(p, p.T)
        assert np.all(np.linalg.eigvalsh(p) > 0)
        nis.append(est.nis_)
        assert est.nis_ >= 0
        assert est.nis_dof_ == 3 and est.innovation_.shape == (3,)
    # Mean NIS over a stream is about the number of channels (3) when the noise is right; the
    # default R is deliberately conservative (model error), so below 3 but not zero.
    assert 0.05 < np.mean(nis[10:]) < 3.0
    assert est.events_ == []


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_divergence_guard_reinitialises_and_records(cls, nominal):
    est = cls(max_abs_vy_m_s=0.01).reset()  # a bound the stream's vy exceeds
    out = est.run(nominal)
    assert est.events_ and all("re-initialised" in reason for _, reason in est.events_)
    assert np.all(np.isfinite(out.to_numpy()))
    assert out["vy"].abs().max() < 0.05


def test_time_gap_is_split_into_predictions(nominal):
    gap = nominal.drop(index=range(100, 140))  # 0.2 s without samples
    out = EKF().run(gap)
    assert np.all(np.isfinite(out.to_numpy()))
    err = out["vy"].to_numpy() - gap["true_vy"].to_numpy()
    assert np.sqrt(np.mean(err**2)) < 0.1


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_time_gaps_on_the_plants_dlc_are_bridged(cls, reference_dlc):
    """Issue 23: the nominal stream above holds little vy (RMS 0.056 m/s; vy = 0 passes its
    0.1 m/s bound). On the plant's 70 km/h DLC, five 0.2 s gaps where |vy| is large (no sample,
    so no steering either): RMSE within 0.35 x the truth's RMS (measured 0.269 ekf, 0.267 ukf;
    vy = 0: 1.0, vy x 2: 1.004, vy 0.5 s late: 1.63) and within 1.2 x the clean run's on the
    same samples + 0.02 x RMS (measured 1.143 / 1.132 x clean)."""
    from tests.estimators.checks import DLC70_GAPS_S, DLC70_RUN, check_gaps

    check_gaps(cls, reference_dlc.stream(DLC70_RUN), DLC70_GAPS_S, ratio=0.35, clean_factor=1.2)
