import numpy as np
import pytest

from estimators.luenberger import LuenbergerObserver
from estimators.observers import SPEED_GRID_M_S, gain_schedule
from estimators.sliding_mode import SlidingModeObserver


@pytest.mark.parametrize("speed", [0.0, 5.0, 13.5, 30.0])
def test_error_dynamics_have_the_placed_poles(speed):
    table = gain_schedule("sedan_d", 1.0, 1.0, 2.0)
    row = table[int(np.argmin(np.abs(SPEED_GRID_M_S - speed)))]
    a, c, gain = row[0:4].reshape(2, 2), row[6:10].reshape(2, 2), row[12:16].reshape(2, 2)
    placed = np.sort_complex(np.linalg.eigvals(a - gain @ c))
    wanted = np.sort_complex(2.0 * np.linalg.eigvals(a))
    np.testing.assert_allclose(placed, wanted, rtol=1e-6)
    assert np.all(placed.real < 0)


@pytest.mark.parametrize("cls", [LuenbergerObserver, SlidingModeObserver])
def test_observer_converges_from_a_wrong_start(cls, nominal):
    est = cls().reset()
    est.vy_ = 1.0  # a 1 m/s initial error (state set directly, as a test only)
    errs = []
    for rec in nominal.to_dict("records"):
        out = est.step(rec)
        errs.append(out["vy"] - rec["true_vy"])
    errs = np.abs(np.asarray(errs))
    # Slowest placed pole at 15 m/s is about 2 x 9 = 18 1/s: after 1 s the start is forgotten.
    assert errs[200:].max() < 0.1
