"""The compiled batch ``run`` of the Gaussian filters equals their per-step path.

Every output column, ``events_``, ``rejected_`` and the diagnostics the filter keeps, on a
stream that visits every branch of the step (:mod:`tests.estimators.batch_streams`).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from estimators import gaussian
from estimators.ekf import EKF
from estimators.linear_kf import LinearKF
from estimators.ukf import UKF
from tests.estimators.batch_streams import (
    assert_same_events,
    assert_streaming_goes_on_after_run,
    everything,
    step_loop,
)

ATOL = 1e-9
FILTERS = {
    "ekf": lambda: EKF(),
    "ukf": lambda: UKF(),
    "linear_kf": lambda: LinearKF(),
    "ekf_not_adaptive": lambda: EKF(adaptive=False),
    # A divergence bound the stream's vy exceeds: re-initialisations happen.
    "ekf_reinit": lambda: EKF(max_abs_vy_m_s=0.05),
}


@pytest.fixture(scope="module")
def stream():
    return everything()


def state_of(est) -> dict:
    return {
        "x": est.x_, "P": est.P_, "r_std": est.r_std_, "innovation": est.innovation_,
        "nis": est.nis_, "nis_dof": est.nis_dof_, "nll": est.nll_, "nis_sum": est.nis_sum_,
        "nis_dof_sum": est.nis_dof_sum_, "rest_r_var": est.rest_r_var_,
        "n_adapted": est.n_adapted_, "n_rest": est.n_rest_, "motion": est.motion_.value,
        "started": est.started_, "resting": est.resting_, "gated": est._gated_run,
        "guard": est.guard_.memory, "t_prev": est.t_prev_,
    }


def assert_same_state(a: dict, b: dict) -> None:
    for key in a:
        if isinstance(a[key], np.ndarray | float):
            np.testing.assert_allclose(a[key], b[key], rtol=0, atol=ATOL, err_msg=key)
        else:
            assert a[key] == b[key], key


@pytest.mark.parametrize("name", list(FILTERS))
def test_run_equals_step_loop(name, stream):
    est = FILTERS[name]()
    ran = est.run(stream)
    run_state, run_events, run_rejected = state_of(est), list(est.events_), dict(est.rejected_)
    run_nis = est.run_diagnostics_[["nis", "nis_dof"]].to_numpy()
    nis: list = []
    looped = step_loop(est, stream, nis)
    np.testing.assert_allclose(run_nis, np.array(nis), rtol=0, atol=ATOL)
    np.testing.assert_allclose(ran[list(est.outputs)].to_numpy(), looped, rtol=0, atol=ATOL)
    assert_same_events(run_events, est.events_)
    assert run_rejected == dict(est.rejected_)
    assert_same_state(run_state, state_of(est))


def test_stream_exercises_every_branch(stream):
    est = EKF()
    est.run(stream)
    reasons = " | ".join(r for _, r in est.events_)
    for what in ("vx rejected", "steering_wheel_angle rejected: |",
                 "steering_wheel_angle rejected: rate", "ay rejected", "yaw_rate rejected",
                 "ay gated", "yaw_rate gated"):
        assert what in reasons, what
    dt = np.diff(stream["t"].to_numpy())
    assert dt.max() > 5 * gaussian.MAX_STEP_S  # gaps split into sub-steps
    # Rest, reverse and forward all visited: the motion gate on the measured speed.
    vx = stream["vx"].to_numpy()
    assert (vx < -0.5).any() and (np.abs(vx) < 0.3).any() and (vx > 0.5).any()
    assert not np.isfinite(stream[list(est.required_channels)].to_numpy()).all()
    est = FILTERS["ekf_reinit"]()
    est.run(stream)
    assert any("re-initialised" in r for _, r in est.events_)


@pytest.mark.parametrize("name", ["ekf", "linear_kf"])
def test_streaming_goes_on_after_run(name, stream):
    """After ``run`` on the first part, ``step`` on the rest gives the step loop's numbers."""
    assert_streaming_goes_on_after_run(FILTERS[name](), stream, len(stream) // 2, ATOL)


def test_fallback_without_compiler_gives_the_same_numbers(stream, monkeypatch):
    short = stream.iloc[2300:2900].reset_index(drop=True)  # driving, with faults and a gap
    compiled = EKF().run(short)
    monkeypatch.setenv("LVT_NO_CODEGEN", "1")
    monkeypatch.setattr(gaussian, "_BATCH_CACHE", {})
    est = EKF()
    fallback = est.run(short)
    runner = next(iter(gaussian._BATCH_CACHE.values()))
    assert runner.scan.backend == "casadi"
    np.testing.assert_allclose(fallback.to_numpy(), compiled.to_numpy(), rtol=0, atol=ATOL)


def test_noise_file_edited_on_disk_is_read_again(tmp_path):
    """reset() remembers parsed files, but never past an edit of the file."""
    from importlib import resources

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
    assert est.fn_.inputs[0][est.layout_["gate2"], 0].tolist() == [9.0] * 3  # in use
