"""Each estimator on the simulated reference ISO 3888-1 DLC records on mu = 1.0.

The records come from the session fixture ``reference_dlc`` (tests/conftest.py): left then
right DLC at 30, 50 and 70 km/h, seed 0, default sensors (offsets and noise included).

Measured on this commit (RMSE of vy in m/s; RMS of the true vy in brackets; the filters with
their shipped maximum-likelihood tunings, every model-based estimator on the identified
``sedan_d``; ``PYTHONPATH=. python benchmarks/robust_table.py`` prints these and the faulted
cases):

=============  ==============  ==============  ==============
estimator      30 km/h (0.054) 50 km/h (0.015) 70 km/h (0.237)
=============  ==============  ==============  ==============
ekf            0.0034          0.0145          0.0559
ukf            0.0034          0.0145          0.0559
linear_kf      0.0033          0.0150          0.0555
luenberger     0.0037          0.0180          0.0657
sliding_mode   0.0036          0.0174          0.0652
kinematic      0.042           0.104           0.135
=============  ==============  ==============  ==============

(Before issue 9's work, same records: ekf 0.0055 / 0.0246 / 0.0788, luenberger 0.0045 /
0.0201 / 0.0692, sliding_mode 0.0047 / 0.0204 / 0.0692.)

At 50 km/h this car is close to its tangent speed (steady-state vy crosses zero at about
51 km/h, see tests/vehicle/test_plant.py), so the true vy is tiny and the error is dominated by
the sensors' per-run offsets; the bound there is about 1.5 x the measured RMSE and at least
4 x better than the drifting kinematic integrator. At 30 and 70 km/h, where there is lateral
velocity to estimate, each model-based estimator must recover it: normalized RMSE (RMSE / RMS
of the truth) below 0.35 (measured 0.061-0.069 at 30 km/h, 0.23-0.28 at 70 km/h).
"""

import numpy as np
import pytest

import estimators

MODEL_BASED = ("ekf", "ukf", "linear_kf", "luenberger", "sliding_mode")
RMSE_BOUND_50_M_S = {"ekf": 0.022, "ukf": 0.022, "linear_kf": 0.022, "luenberger": 0.027,
                     "sliding_mode": 0.026}
NRMSE_BOUND = 0.35


def _rmse(reference_dlc, run_id, name):
    st = reference_dlc.stream(run_id)
    out = estimators.make(name).run(st)
    err = out["vy"].to_numpy() - st["true_vy"].to_numpy()
    assert np.all(np.isfinite(err))
    return float(np.sqrt(np.mean(err**2))), float(np.sqrt(np.mean(st["true_vy"] ** 2)))


@pytest.mark.parametrize("name", MODEL_BASED)
def test_converges_on_dlc_50kmh(reference_dlc, name):
    rmse, _ = _rmse(reference_dlc, 1, name)
    kin, _ = _rmse(reference_dlc, 1, "kinematic")
    assert rmse < RMSE_BOUND_50_M_S[name]
    assert rmse < kin / 4


@pytest.mark.parametrize("run_id", [0, 2], ids=["30kmh", "70kmh"])
@pytest.mark.parametrize("name", MODEL_BASED)
def test_recovers_lateral_velocity_at_30_and_70(reference_dlc, name, run_id):
    rmse, rms_true = _rmse(reference_dlc, run_id, name)
    assert rmse / rms_true < NRMSE_BOUND


def test_kinematic_baseline_drifts(reference_dlc):
    """The open-loop integrator is the motivation for the others: it drifts with the offsets."""
    rmse, rms_true = _rmse(reference_dlc, 1, "kinematic")
    assert rmse > rms_true
