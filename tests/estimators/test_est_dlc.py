"""Each estimator on a simulated ISO 3888-1 DLC at 50 km/h, mu = 1.0 (slow: one simulation)."""

import numpy as np
import pytest

import estimators

pytestmark = pytest.mark.slow

# Bounds from a run on this commit (seed 0): ekf 0.013, ukf 0.013, luenberger 0.009,
# sliding_mode 0.010, kinematic 0.107 m/s RMSE. Each bound is about 1.5 x that figure, so a
# regression shows; the kinematic bound only asserts it stays a drifting baseline.
RMSE_BOUND_M_S = {"ekf": 0.02, "ukf": 0.02, "luenberger": 0.015, "sliding_mode": 0.015,
                  "kinematic": 0.2}


@pytest.fixture(scope="module")
def dlc():
    pytest.importorskip("vehicle.simulate")
    from vehicle.grids import dlc_scenario
    from vehicle.simulate import simulate

    return simulate([dlc_scenario(speed_kmh=50, mu=1.0, seed=0)]).samples


@pytest.mark.parametrize("name", sorted(RMSE_BOUND_M_S))
def test_converges_on_dlc_50kmh(dlc, name):
    out = estimators.make(name).run(dlc)
    err = out["vy"].to_numpy() - dlc["true_vy"].to_numpy()
    assert np.all(np.isfinite(err))
    assert np.sqrt(np.mean(err**2)) < RMSE_BOUND_M_S[name]
