"""Fault injection: every registered estimator through the faults real logs have (issue 9.3).

The record is the reference 70 km/h DLC on mu 1 (``reference_dlc`` run 2, simulated with the
default sensors). Faults (``tests/estimators/faults.py``): five 27,900 deg steering glitches,
single-sample spikes in ay / yaw rate / vx, dropouts, a stuck yaw-rate channel, NaN / inf
bursts in every channel, a bias step (0.3 m/s^2 ay = a 1.75 deg bank, 0.005 rad/s yaw rate)
and 10 s of idle-accelerometer rest in front of the record.

Every estimator must return finite outputs on every fault. Every model-based estimator (the
friction EKF ``ekf_mu`` too) must keep its RMSE over the record within 0.35 x the RMS of the
record's true vy (0.237 m/s) and within 1.1 x its clean RMSE + 0.02 x that RMS on every fault
(``checks.check_fault``; issue 23: before, 1.5 x clean + 0.02 m/s, loose beside the <= 3.6 %
changes measured). vy = 0 gives 1.0 x the truth's RMS, vy x 2 1.06-1.07, vy 0.5 s late 1.58
(ekf, every fault).

Measured on this commit (RMSE m/s; clean / glitches / spikes / dropouts / stuck / nan / bias
step / rest): ekf 0.0559 / 0.0559 / 0.0560 / 0.0557 / 0.0564 / 0.0558 / 0.0541 / 0.0559;
linear_kf 0.0555 / 0.0555 / 0.0555 / 0.0554 / 0.0560 / 0.0555 / 0.0543 / 0.0555; luenberger
0.0657 / 0.0657 / 0.0656 / 0.0656 / 0.0668 / 0.0656 / 0.0640 / 0.0657; sliding_mode 0.0652 /
0.0652 / 0.0651 / 0.0653 / 0.0672 / 0.0651 / 0.0634 / 0.0652 (before this work the glitches
alone took the observers from 0.069 to 2.07 and 1.75 m/s).

Measured for issue 23 (RMSE / RMS of the true vy, clean; then fault / clean for glitches,
spikes, dropouts, stuck, nan, bias step, rest): ekf 0.244; 1.000 / 1.000 / 0.993 / 1.034 /
0.999 / 0.977 / 0.999; linear_kf 0.234; 1.000 / 1.000 / 0.998 / 1.009 / 1.000 / 0.979 /
1.000; ukf 0.244; 1.000 / 1.000 / 0.993 / 1.036 / 0.999 / 0.976 / 1.000; luenberger 0.277;
1.000 / 0.999 / 0.999 / 1.017 / 1.000 / 0.974 / 1.000; sliding_mode 0.275; 1.000 / 0.999 /
1.001 / 1.030 / 0.999 / 0.972 / 1.000; ekf_mu 0.253; 1.000 / 1.000 / 0.992 / 1.034 / 1.001 /
0.964 / 0.998. Not bounded beyond finiteness: the kinematic integrator (it integrates the
offsets: 0.569 clean, up to 17.7 x clean with the rest fault's offset, as it should) and the
learned estimators (their own tests cover their accuracy; this test runs them on the faults).
"""

import numpy as np
import pytest

import estimators
from estimators.registry import ours
from tests.estimators.checks import check_fault
from tests.estimators.faults import FAULTS, GLITCH_RAD

MODEL_BASED = ("ekf", "ukf", "luenberger", "sliding_mode", "linear_kf")
#: The estimators whose RMSE through a fault is bounded (``check_fault``).
BOUNDED = (*MODEL_BASED, "ekf_mu")
FAULT_RATIO = 0.35  # x RMS(true vy); measured <= 0.283 (sliding_mode, the stuck channel)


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
            for name in BOUNDED if name in ours()}


@pytest.mark.parametrize("fault", list(FAULTS))
@pytest.mark.parametrize("name", ours())
def test_every_estimator_survives_every_fault(record, clean_rmse, name, fault):
    est = estimators.make(name)
    if est.tags.needs_fit:
        pytest.skip("needs fitting")
    if name in clean_rmse:  # finite, and near the truth and the clean run
        check_fault(lambda: est, record, FAULTS[fault], FAULT_RATIO, clean_factor=1.1,
                    slack=0.02, clean_rmse=clean_rmse[name])
        return
    out = est.run(FAULTS[fault](record))
    assert np.all(np.isfinite(out.drop(columns="t").to_numpy())), f"{name}: non-finite output"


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
