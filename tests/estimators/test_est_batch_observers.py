"""The compiled batch ``run`` of the scheduled observers and of the kinematic integrator
equals their per-step path: every output, ``events_``, ``rejected_`` and the state that
streaming goes on from, on a stream that visits every branch of the step."""

from __future__ import annotations

import numpy as np
import pytest

from estimators import observers, observers_batch
from estimators.kinematic import KinematicIntegrator
from estimators.luenberger import LuenbergerObserver
from estimators.sliding_mode import SlidingModeObserver
from tests.estimators.batch_streams import (
    assert_same_events,
    assert_streaming_goes_on_after_run,
    everything,
    step_loop,
)

ATOL = 1e-9
ESTIMATORS = {
    "luenberger": lambda: LuenbergerObserver(),
    "sliding_mode": lambda: SlidingModeObserver(),
    "kinematic": lambda: KinematicIntegrator(),
    "kinematic_offset": lambda: KinematicIntegrator(vy_initial=0.3),
}


@pytest.fixture(scope="module")
def stream():
    return everything(seed=1)


def state_of(est) -> dict:
    state = {"vy": est.vy_, "held": list(est.held_), "motion": est.gate_.motion,
             "guard": est.guard_.memory, "t_prev": est.t_prev_}
    if hasattr(est, "x_"):
        state.update(x=est.x_.copy(), started=est.started_)
    return state


def assert_same_state(a: dict, b: dict) -> None:
    for key in a:
        if isinstance(a[key], np.ndarray | float):
            np.testing.assert_allclose(a[key], b[key], rtol=0, atol=ATOL, err_msg=key)
        elif key == "held":
            np.testing.assert_allclose(a[key], b[key], rtol=0, atol=ATOL, err_msg=key)
        else:
            assert a[key] == b[key], key


def assert_run_equals_step(est, stream):
    ran = est.run(stream)
    run_state, run_events = state_of(est), list(est.events_)
    run_rejected = dict(est.guard_.rejected)
    looped = step_loop(est, stream)
    np.testing.assert_allclose(ran[list(est.outputs)].to_numpy(), looped, rtol=0, atol=ATOL)
    assert_same_events(run_events, est.events_)
    assert run_rejected == dict(est.guard_.rejected)
    assert_same_state(run_state, state_of(est))
    return run_events


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_run_equals_step_loop(name, stream):
    est = ESTIMATORS[name]()
    events = assert_run_equals_step(est, stream)
    reasons = " | ".join(r for _, r in events)
    for channel in est.required_channels:  # the stream trips the guard on every channel
        assert f"{channel} rejected" in reasons


@pytest.mark.parametrize("cls", [LuenbergerObserver, SlidingModeObserver])
def test_restarts_are_the_same(cls, stream, monkeypatch):
    # A divergence bound the stream's vy exceeds: the observer restarts, in both paths.
    monkeypatch.setattr(observers, "MAX_ABS_VY_M_S", 0.02)
    events = assert_run_equals_step(cls(), stream)
    assert any("restarted" in r for _, r in events)


@pytest.mark.parametrize("name", ["luenberger", "kinematic"])
def test_streaming_goes_on_after_run(name, stream):
    assert_streaming_goes_on_after_run(ESTIMATORS[name](), stream, len(stream) // 2 + 7, ATOL)


def test_schedule_along_speeds_is_the_schedule_at_each_speed():
    est = LuenbergerObserver().reset()
    speeds = np.array([-3.0, 0.0, 0.25, 0.5, 7.3, 33.33, 69.99, 70.0, 90.0])
    along = est.matrices_along(speeds)
    for k, v in enumerate(speeds):
        for m_along, m_at in zip(along, est.matrices_at(float(v)), strict=True):
            np.testing.assert_array_equal(m_along[k], m_at)


def test_held_speed_is_the_last_plausible_reading_before():
    vx = np.array([np.nan, 3.0, 150.0, np.nan, 4.0, 5.0])
    np.testing.assert_array_equal(observers_batch.held_speeds(vx, 1.5),
                                  [1.5, 1.5, 3.0, 3.0, 3.0, 4.0])


def test_fallback_without_compiler_gives_the_same_numbers(stream, monkeypatch):
    short = stream.iloc[2300:2700].reset_index(drop=True)
    compiled = SlidingModeObserver().run(short)
    monkeypatch.setenv("LVT_NO_CODEGEN", "1")
    monkeypatch.setattr(observers_batch, "_RUNNERS", {})
    fallback = SlidingModeObserver().run(short)
    assert next(iter(observers_batch._RUNNERS.values())).backend == "casadi"
    np.testing.assert_allclose(fallback.to_numpy(), compiled.to_numpy(), rtol=0, atol=ATOL)
