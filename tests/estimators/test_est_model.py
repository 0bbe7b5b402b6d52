import pickle

import numpy as np
import pytest

from estimators.codegen import compiled
from estimators.model import Input, Output, State, model_params, single_track

MODEL = single_track()


def _fd_jacobian(fun, x, eps=1e-6):
    cols = []
    for i in range(len(x)):
        dx = np.zeros(len(x))
        dx[i] = eps
        cols.append((fun(x + dx) - fun(x - dx)) / (2 * eps))
    return np.column_stack(cols)


@pytest.mark.parametrize(
    "x", [np.array([14.0, 0.3, 0.25]), np.array([25.0, -1.2, -0.4]), np.array([0.0, 0.05, 0.1])]
)
def test_jacobians_match_finite_differences(x):
    u = np.array([0.04, -1.5])
    dt = 0.005
    x_next, jac = (np.asarray(m) for m in MODEL.discrete_jac(x, u, dt))
    fd = _fd_jacobian(lambda s: np.asarray(MODEL.discrete(s, u, dt)).ravel(), x)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-8)
    y, h = (np.asarray(m) for m in MODEL.h_jac(x, u))
    fd_h = _fd_jacobian(lambda s: np.asarray(MODEL.h(s, u)).ravel(), x)
    np.testing.assert_allclose(h, fd_h, rtol=1e-6, atol=1e-8)


def test_axle_stiffness_comes_from_the_tyre_law():
    from vehicle.params import load_vehicle
    from vehicle.tyre import cornering_stiffness

    v = load_vehicle("sedan_d")
    p = model_params("sedan_d")
    front, rear = v.static_axle_load_n
    assert p.front.cornering_stiffness_n_rad == pytest.approx(
        2 * cornering_stiffness(front / 2, v.tyre))
    assert p.rear.cornering_stiffness_n_rad == pytest.approx(
        2 * cornering_stiffness(rear / 2, v.tyre))
    # Nominal friction scales the peak only.
    half = model_params("sedan_d", mu_nominal=0.5)
    assert half.front.peak_force_n == pytest.approx(0.5 * p.front.peak_force_n)
    assert half.front.cornering_stiffness_n_rad == p.front.cornering_stiffness_n_rad


def test_linear_slope_is_the_cornering_stiffness():
    # d(ay)/d(delta) at straight running is K_f / m.
    _, _, _, d = MODEL.lateral_linearisation(20.0)
    assert d[1, 0] == pytest.approx(MODEL.params.front.cornering_stiffness_n_rad
                                    / MODEL.params.mass_kg)


def test_force_saturates_at_nominal_peak():
    x = np.array([20.0, 0.0, 0.0])
    u = np.zeros(2)
    u[Input.ROAD_WHEEL_ANGLE] = 0.3  # far past the peak slip angle
    ay = float(np.asarray(MODEL.h(x, u))[Output.AY, 0])
    peak = MODEL.params.front.peak_force_n / MODEL.params.mass_kg
    assert 0.9 * peak < ay < peak


def test_finite_at_standstill_and_straight_running_is_an_equilibrium():
    x0 = np.zeros(3)
    xdot = MODEL.dynamics(0.0, x0, np.zeros(2))
    np.testing.assert_array_equal(xdot, np.zeros(3))
    x = np.zeros(3)
    x[State.VY] = 0.5
    xdot = MODEL.dynamics(0.0, x, np.array([0.1, 0.0]))
    assert np.all(np.isfinite(xdot)) and xdot[State.VY] < 0  # tyres damp vy out at rest


def test_compiled_matches_casadi_and_pickles():
    fast = compiled(MODEL.discrete_jac)
    x, u = np.array([14.0, 0.3, 0.25]), np.array([0.04, -1.5])
    x_next, jac = (a.copy() for a in fast(x, u, 0.005))
    ref_x, ref_j = (np.asarray(m) for m in MODEL.discrete_jac(x, u, 0.005))
    np.testing.assert_allclose(x_next, ref_x, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(jac, ref_j, rtol=1e-14, atol=1e-14)
    twin = pickle.loads(pickle.dumps(fast))
    np.testing.assert_array_equal(twin(x, u, 0.005)[1], jac)


def test_casadi_fallback_gives_the_same_numbers(monkeypatch):
    from estimators import codegen

    fast = codegen.FastFunction(MODEL.h_jac, None)
    assert fast.backend == "casadi"
    x, u = np.array([14.0, 0.3, 0.25]), np.array([0.04, -1.5])
    ref = compiled(MODEL.h_jac)(x, u)
    for a, b in zip(fast(x, u), ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)
