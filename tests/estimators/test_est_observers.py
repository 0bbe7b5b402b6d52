import numpy as np
import pytest

from estimators.luenberger import LuenbergerObserver
from estimators.observers import SPEED_GRID_M_S, gain_schedule
from estimators.params import load_single_track
from estimators.sliding_mode import SlidingModeObserver

ORACLE = load_single_track("sedan_d_oracle")


@pytest.mark.parametrize("speed", [0.0, 5.0, 13.5, 30.0])
def test_error_dynamics_have_the_placed_poles(speed):
    a_all, _, c_all, _, l_all, _ = gain_schedule(ORACLE, 1.0, 1.0, 2.0, 0.2)
    k = int(np.argmin(np.abs(SPEED_GRID_M_S - speed)))
    a, c, gain = a_all[k], c_all[k], l_all[k]
    placed = np.sort_complex(np.linalg.eigvals(a - gain @ c))
    # Lateral poles at 2 x the open-loop ones of (vy, r); the offsets' at -0.2 and -0.24 1/s.
    wanted = np.sort_complex(np.concatenate([2.0 * np.linalg.eigvals(a[:2, :2]),
                                             [-0.2, -0.24]]))
    np.testing.assert_allclose(placed, wanted, rtol=1e-6)
    assert np.all(placed.real < 0)


@pytest.mark.parametrize("cls", [LuenbergerObserver, SlidingModeObserver])
def test_observer_converges_from_a_wrong_start(cls, nominal):
    est = cls(vehicle=ORACLE).reset()
    est.vy_ = 1.0  # a 1 m/s initial error (state set directly, as a test only)
    errs = []
    for rec in nominal.to_dict("records"):
        out = est.step(rec)
        errs.append(out["vy"] - rec["true_vy"])
    errs = np.abs(np.asarray(errs))
    # Slowest placed pole at 15 m/s is about 2 x 9 = 18 1/s: after 1 s the start is forgotten.
    assert errs[200:].max() < 0.1
