import pickle

import numpy as np
import pytest

from estimators.codegen import compiled
from estimators.model import N_X, Input, Output, State, model_params, single_track
from estimators.params import load_single_track

MODEL = single_track("sedan_d_oracle")


def _x(vx, vy, r, b_r=0.0, b_ay=0.0):
    x = np.zeros(N_X)
    x[State.VX], x[State.VY], x[State.YAW_RATE] = vx, vy, r
    x[State.YAW_RATE_BIAS], x[State.AY_BIAS] = b_r, b_ay
    return x


def _fd_jacobian(fun, x, eps=1e-6):
    cols = []
    for i in range(len(x)):
        dx = np.zeros(len(x))
        dx[i] = eps
        cols.append((fun(x + dx) - fun(x - dx)) / (2 * eps))
    return np.column_stack(cols)


@pytest.mark.parametrize(
    "x", [_x(14.0, 0.3, 0.25, 0.01, 0.2), _x(25.0, -1.2, -0.4), _x(0.0, 0.05, 0.1)]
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


def test_axle_law_comes_from_the_single_track_parameters():
    st = load_single_track("sedan_d_oracle")
    p = model_params(st)
    front, rear = st.static_axle_load_n
    assert p.front.cornering_stiffness_n_rad == st.cornering_stiffness_front_n_rad
    assert p.rear.cornering_stiffness_n_rad == st.cornering_stiffness_rear_n_rad
    assert p.front.peak_force_n == pytest.approx(st.peak_friction * front)
    assert p.rear.peak_force_n == pytest.approx(st.peak_friction * rear)
    assert p.front.shape == st.tyre_shape
    # Nominal friction scales the peak only.
    half = model_params(st, mu_nominal=0.5)
    assert half.front.peak_force_n == pytest.approx(0.5 * p.front.peak_force_n)
    assert half.front.cornering_stiffness_n_rad == p.front.cornering_stiffness_n_rad


def test_model_cache_follows_the_parameter_contents(tmp_path):
    from estimators.params import single_track_to_toml

    st = load_single_track("sedan_d_oracle")
    path = tmp_path / "car.toml"
    path.write_text(single_track_to_toml(st))
    first = single_track(path)
    assert first is single_track(st)  # same contents, same model
    path.write_text(single_track_to_toml(st.with_(
        cornering_stiffness_front_n_rad=1.2 * st.cornering_stiffness_front_n_rad)))
    edited = single_track(path)
    assert edited is not first
    assert edited.params.front.cornering_stiffness_n_rad == pytest.approx(
        1.2 * first.params.front.cornering_stiffness_n_rad)


def test_offsets_shift_the_outputs_and_stay_constant():
    u = np.array([0.03, 0.5])
    x = _x(20.0, 0.2, 0.1)
    y0 = np.asarray(MODEL.h(x, u)).ravel()
    y1 = np.asarray(MODEL.h(_x(20.0, 0.2, 0.1, 0.01, 0.3), u)).ravel()
    np.testing.assert_allclose(y1 - y0, [0.01, 0.3, 0.0], atol=1e-12)
    xdot = MODEL.dynamics(0.0, _x(20.0, 0.2, 0.1, 0.01, 0.3), u)
    assert xdot[State.YAW_RATE_BIAS] == 0.0 and xdot[State.AY_BIAS] == 0.0
    # The offsets do not feed back into the motion: same dynamics with and without.
    np.testing.assert_array_equal(xdot[:3], MODEL.dynamics(0.0, x, u)[:3])


def test_no_estimator_module_imports_the_plant_or_the_sensor_simulator():
    import ast
    from pathlib import Path

    import estimators

    forbidden = ("vehicle.tyre", "vehicle.sensors", "vehicle.simulate", "vehicle.plant",
                 "vehicle.driver", "vehicle.manoeuvres", "vehicle.powertrain")
    root = Path(estimators.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        if "lstm" in path.relative_to(root).parts:
            continue  # owned elsewhere (issue 13)
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{path.name}: {n}" for n in names if n.startswith(forbidden)]
    assert offenders == []


def test_linear_slope_is_the_cornering_stiffness():
    # d(ay)/d(delta) at straight running is K_f / m.
    _, _, _, d = MODEL.lateral_linearisation(20.0)
    assert d[1, 0] == pytest.approx(MODEL.params.front.cornering_stiffness_n_rad
                                    / MODEL.params.mass_kg)


def test_force_saturates_at_nominal_peak():
    x = _x(20.0, 0.0, 0.0)
    u = np.zeros(2)
    u[Input.ROAD_WHEEL_ANGLE] = 0.3  # far past the peak slip angle
    ay = float(np.asarray(MODEL.h(x, u))[Output.AY, 0])
    peak = MODEL.params.front.peak_force_n / MODEL.params.mass_kg
    assert 0.9 * peak < ay < peak


def test_finite_at_standstill_and_straight_running_is_an_equilibrium():
    x0 = np.zeros(N_X)
    xdot = MODEL.dynamics(0.0, x0, np.zeros(2))
    np.testing.assert_array_equal(xdot, np.zeros(N_X))
    x = _x(0.0, 0.5, 0.0)
    xdot = MODEL.dynamics(0.0, x, np.array([0.1, 0.0]))
    assert np.all(np.isfinite(xdot)) and xdot[State.VY] < 0  # tyres damp vy out at rest


def test_compiled_matches_casadi_and_pickles():
    fast = compiled(MODEL.discrete_jac)
    x, u = _x(14.0, 0.3, 0.25, 0.01, 0.1), np.array([0.04, -1.5])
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
    x, u = _x(14.0, 0.3, 0.25, 0.01, 0.1), np.array([0.04, -1.5])
    ref = compiled(MODEL.h_jac)(x, u)
    for a, b in zip(fast(x, u), ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)
