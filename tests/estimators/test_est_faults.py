"""Fault injection: every registered estimator through the faults real logs have (issue 9.3).

The record is the reference 70 km/h DLC on mu 1 (``reference_dlc`` run 2, simulated with the
default sensors). Faults (``tests/estimators/faults.py``): five 27,900 deg steering glitches,
single-sample spikes in ay / yaw rate / vx, dropouts, a stuck yaw-rate channel, NaN / inf
bursts in every channel, a bias step (0.3 m/s^2 ay = a 1.75 deg bank, 0.005 rad/s yaw rate)
and 10 s of idle-accelerometer rest in front of the record.

Every estimator must return finite outputs on every fault. Every model-based estimator must
keep its RMSE (over the record) within 1.5 x its clean RMSE + 0.02 m/s on every fault: the
done-when of issue 9 for the steering glitches, applied to all faults.

Measured on this commit (RMSE m/s; clean / glitches / spikes / dropouts / stuck / nan / bias
step / rest): ekf 0.0559 / 0.0559 / 0.0560 / 0.0557 / 0.0564 / 0.0558 / 0.0541 / 0.0559;
linear_kf 0.0555 / 0.0555 / 0.0555 / 0.0554 / 0.0560 / 0.0555 / 0.0543 / 0.0555; luenberger
0.0657 / 0.0657 / 0.0656 / 0.0656 / 0.0668 / 0.0656 / 0.0640 / 0.0657; sliding_mode 0.0652 /
0.0652 / 0.0651 / 0.0653 / 0.0672 / 0.0651 / 0.0634 / 0.0652 (before this work the glitches
alone took the observers from 0.069 to 2.07 and 1.75 m/s).
"""

import numpy as np
import pytest

import estimators
from estimators.registry import ours
from tests.estimators.faults import FAULTS, GLITCH_RAD

MODEL_BASED = ("ekf", "ukf", "luenberger", "sliding_mode", "linear_kf")


@pytest.fixture(scope="module")
def record(reference_dlc):
    return reference_dlc.stream(2)


def _rmse(out, record):
    n0 = len(out) - len(record)  # the rest fault puts samples in front of the record
    err = out["vy"].to_numpy()[n0:] - record["true_vy"].to_numpy()
    return float(np.sqrt(np.mean(err**2)))


@pytest.fixture(scope="module")
def clean_rmse(record):
    return {name: _rmse(estimators.make(name).run(record), record)
            for name in MODEL_BASED if name in ours()}


@pytest.mark.parametrize("fault", list(FAULTS))
@pytest.mark.parametrize("name", ours())
def test_every_estimator_survives_every_fault(record, clean_rmse, name, fault):
    est = estimators.make(name)
    if est.tags.needs_fit:
        pytest.skip("needs fitting")
    stream = FAULTS[fault](record)
    out = est.run(stream)
    assert np.all(np.isfinite(out.drop(columns="t").to_numpy())), f"{name}: non-finite output"
    if name in clean_rmse:
        assert _rmse(out, record) <= 1.5 * clean_rmse[name] + 0.02


@pytest.mark.parametrize("name", [n for n in MODEL_BASED if n in ours()])
def test_glitches_are_rejected_and_counted(record, name):
    est = estimators.make(name)
    est.run(FAULTS["steering_glitches"](record))
    assert est.rejected_["steering_wheel_angle"] == 5
    glitch_events = [r for _, r in est.events_ if r.startswith("steering_wheel_angle")]
    assert len(glitch_events) == 5 and all(f"{GLITCH_RAD:.4g}" in r for r in glitch_events)


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_filters_gate_spikes_within_the_friction_limit(record, name):
    """A 40 m/s^2 spike is beyond the friction limit (the guard); the gate gets the rest."""
    stream = record.copy()
    idx = stream.index[[1000, 2000, 3000]]
    stream.loc[idx, "ay"] += 3.0  # plausible values, but 3 m/s^2 off the model: gated
    est = estimators.make(name)
    out = est.run(stream)
    assert est.rejected_["ay"] == 3
    assert _rmse(out, record) < 1.05 * _rmse(estimators.make(name).run(record), record)
