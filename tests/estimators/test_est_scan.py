"""The classical estimators are each one compiled step (:mod:`estimators.scan`): ``run`` and the
``step`` loop are the same computation, so they agree to the last bit -- outputs, NIS,
``events_``, ``rejected_`` and the carried state -- on a stream that visits every branch of the
step (:mod:`tests.estimators.batch_streams`); streaming goes on after ``run``; a pickled
estimator goes on where it stopped; without a C compiler the CasADi evaluation gives the same
numbers.
"""

from __future__ import annotations

import os
import pickle
from importlib import resources

import numpy as np
import pytest

from estimators import codegen, gaussian, gaussian_step, kinematic, observers
from estimators.ekf import EKF
from estimators.friction import FrictionEKF
from estimators.kinematic import KinematicIntegrator
from estimators.linear_kf import LinearKF
from estimators.luenberger import LuenbergerObserver
from estimators.scan import ScanEstimator
from estimators.sliding_mode import SlidingModeObserver
from estimators.ukf import UKF
from tests.estimators.batch_streams import everything, step_loop

ESTIMATORS = {
    "kinematic": KinematicIntegrator,
    "luenberger": LuenbergerObserver,
    "sliding_mode": SlidingModeObserver,
    "ekf": EKF,
    "ukf": UKF,
    "linear_kf": LinearKF,
    "ekf_mu": FrictionEKF,
    "ekf_not_adaptive": lambda: EKF(adaptive=False),
    # A divergence bound the stream's vy exceeds: re-initialisations happen.
    "ekf_reinit": lambda: EKF(max_abs_vy_m_s=0.05),
}


@pytest.fixture(scope="module")
def stream():
    return everything()


def _step_loop_with_nis(est, stream):
    nis: list = []
    out = step_loop(est, stream, nis if est.tags.gives_nis else None)
    return out, np.array(nis)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_run_is_the_step_loop_to_the_last_bit(name, stream):
    est = ESTIMATORS[name]()
    ran = est.run(stream)
    carry, events, rejected = est.carry_.copy(), list(est.events_), dict(est.rejected_)
    looped, nis = _step_loop_with_nis(est, stream)
    np.testing.assert_array_equal(ran[list(est.outputs)].to_numpy(), looped)
    if est.tags.gives_nis:
        np.testing.assert_array_equal(ran[["nis", "nis_dof"]].to_numpy(), nis)
    assert events == est.events_
    assert rejected == dict(est.rejected_)
    np.testing.assert_array_equal(carry, est.carry_)
    reasons = " | ".join(r for _, r in events)
    for channel in ("vx", "yaw_rate", "ay"):  # the stream trips the guard on every channel
        assert f"{channel} rejected" in reasons


def test_stream_exercises_every_branch(stream):
    est = EKF()
    est.run(stream)
    reasons = " | ".join(r for _, r in est.events_)
    for what in ("vx rejected", "steering_wheel_angle rejected: |",
                 "steering_wheel_angle rejected: rate", "ay rejected", "yaw_rate rejected",
                 "ay gated", "yaw_rate gated"):
        assert what in reasons, what
    dt = np.diff(stream["t"].to_numpy())
    assert dt.max() > 5 * gaussian_step.MAX_STEP_S  # gaps split into sub-steps
    vx = stream["vx"].to_numpy()
    assert (vx < -0.5).any() and (np.abs(vx) < 0.3).any() and (vx > 0.5).any()
    assert not np.isfinite(stream[list(est.required_channels)].to_numpy()).all()
    est = ESTIMATORS["ekf_reinit"]()
    est.run(stream)
    assert any("re-initialised" in r for _, r in est.events_)


@pytest.mark.parametrize("cls", [LuenbergerObserver, SlidingModeObserver])
def test_observer_restarts_are_recorded(cls, stream, monkeypatch):
    # A divergence bound the stream's vy exceeds: the observer restarts, in both paths.
    monkeypatch.setattr(observers, "MAX_ABS_VY_M_S", 0.02)
    est = cls()
    est.run(stream)
    events = list(est.events_)
    step_loop(est, stream)
    assert events == est.events_
    assert any("restarted" in r for _, r in events)


@pytest.mark.parametrize("name", ["kinematic", "luenberger", "ekf", "linear_kf"])
def test_streaming_goes_on_after_run(name, stream):
    est = ESTIMATORS[name]()
    cut = len(stream) // 2 + 7
    head = est.run(stream.iloc[:cut])[list(est.outputs)].to_numpy()
    tail = [[out[o] for o in est.outputs] for out in map(
        est.step, stream.iloc[cut:][["t", *est.required_channels]].to_dict("records"))]
    events = list(est.events_)
    np.testing.assert_array_equal(np.vstack([head, tail]), step_loop(est, stream))
    assert events == est.events_


@pytest.mark.parametrize("name", ["kinematic", "sliding_mode", "ukf"])
def test_a_pickled_estimator_goes_on_where_it_stopped(name, stream):
    est = ESTIMATORS[name]()
    records = stream[["t", *est.required_channels]].to_dict("records")
    est.reset()
    for sample in records[:1500]:
        est.step(sample)
    twin = pickle.loads(pickle.dumps(est))
    a = [est.step(s)["vy"] for s in records[1500:]]
    b = [twin.step(s)["vy"] for s in records[1500:]]
    assert a == b and twin.events_ == est.events_


def test_a_long_gap_in_a_stream_takes_the_general_path(stream):
    """More sub-steps than the streaming workspace holds (a 2 s gap at 20 ms per sub-step)."""
    st = stream.iloc[3000:3400].copy()
    st.loc[st.index[200]:, "t"] += 2.0
    est = EKF()
    np.testing.assert_array_equal(est.run(st)[list(est.outputs)].to_numpy(),
                                  step_loop(est, st))


@pytest.mark.parametrize("module, cls, cache", [
    (gaussian, EKF, "_SCANS"), (observers, SlidingModeObserver, "_RUNNERS"),
    (kinematic, KinematicIntegrator, "_SCAN")])
def test_fallback_without_compiler_gives_the_same_numbers(stream, monkeypatch, module, cls,
                                                          cache):
    short = stream.iloc[2300:2900].reset_index(drop=True)  # driving, with faults and a gap
    compiled = cls().run(short)
    monkeypatch.setenv("LVT_NO_CODEGEN", "1")
    monkeypatch.setattr(module, cache, {})
    est = cls()
    fallback = est.run(short)
    assert est._scan().backend == "casadi"
    np.testing.assert_allclose(fallback.to_numpy(), compiled.to_numpy(), rtol=0, atol=1e-12)
    looped = step_loop(est, short.iloc[:200])
    np.testing.assert_array_equal(looped, fallback[list(est.outputs)].to_numpy()[:200])


def test_every_classical_estimator_is_one_compiled_step():
    for make in ESTIMATORS.values():
        est = make()
        assert isinstance(est, ScanEstimator)
        assert type(est)._step is ScanEstimator._step  # no Python step of its own


def test_schedule_interpolates_the_table_linearly():
    est = LuenbergerObserver().reset()
    grid = observers.SPEED_GRID_M_S
    at_grid = est.schedule_along(grid[[0, 10, 60]])
    np.testing.assert_array_equal(at_grid, est.flat_table_[[0, 10, 60]])
    mid = est.schedule_along(np.array([0.5 * (grid[10] + grid[11])]))[0]
    np.testing.assert_allclose(mid, 0.5 * (est.flat_table_[10] + est.flat_table_[11]),
                               rtol=1e-12)
    # Clipped to the grid: below 0 the first entry, beyond the top the last one.
    np.testing.assert_array_equal(est.schedule_along(np.array([-3.0]))[0], est.flat_table_[0])
    np.testing.assert_allclose(est.schedule_along(np.array([500.0]))[0], est.flat_table_[-1],
                               rtol=1e-5)


def test_held_speed_is_the_last_plausible_reading_before():
    vx = np.array([np.nan, 3.0, 150.0, np.nan, 4.0, 5.0])
    np.testing.assert_array_equal(observers.held_speeds(vx, 1.5),
                                  [1.5, 1.5, 3.0, 3.0, 3.0, 4.0])


def test_noise_file_edited_on_disk_is_read_again(tmp_path):
    """reset() remembers parsed files, but never past an edit of the file."""
    text = (resources.files("estimators.data.tuning") / "default.toml").read_text()
    path = tmp_path / "noise.toml"
    path.write_text(text)
    est = EKF(noise=path).reset()
    assert est.resolved_noise().gate_sigma == 5.0
    path.write_text(text.replace("gate_sigma = 5.0", "gate_sigma = 3.0"))
    stamp = path.stat().st_mtime_ns
    os.utime(path, ns=(stamp + 10**9, stamp + 10**9))  # a later modification time, surely
    est.reset()
    assert est.resolved_noise().gate_sigma == 3.0
    assert est.consts_[gaussian_step.CONSTS.index("gate2")] == 9.0  # in use


def test_workspace_one_row_call_equals_the_loop():
    est = EKF().reset()
    scan = est._scan()
    rows = np.zeros((3, scan.n_row))
    rows[:, 0] = [0.0, 0.005, 0.01]
    rows[:, 1] = [0.0, 0.005, 0.005]
    rows[:, 2] = rows[:, 1]
    rows[:, 3] = 1.0
    carry, outs = scan(est.carry_, rows, est.consts_)
    ws = codegen.ScanWorkspace(scan, max_rows=4)
    ws.load(est.carry_)
    ws.consts[:] = est.consts_
    for k in range(3):
        ws.rows[0] = rows[k]
        ws(1)
        np.testing.assert_array_equal(ws.outs[0], outs[k])
    np.testing.assert_array_equal(ws.carry, carry)
