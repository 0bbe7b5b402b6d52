import numpy as np
import pytest

from estimators import observers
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
    records = nominal.to_dict("records")
    est = cls(vehicle=ORACLE).reset()
    est.step(records[0])
    # A 1 m/s initial error (the carried state set directly, as a test only).
    est.carry_[observers.CARRY["x"].start + observers.VY] += 1.0
    wrong = np.array([0.0] + [est.step(rec)["vy"] for rec in records[1:]])
    right = cls(vehicle=ORACLE).run(nominal)["vy"].to_numpy()
    gap = np.abs(wrong - right)
    assert gap[1:20].max() > 0.5  # the error was there, and the state carries it
    # Slowest placed lateral pole at 15 m/s is about 2 x 9 = 18 1/s: after 1 s the start is
    # forgotten but for the part the slow offset states (0.2 1/s) took up (measured 1.6-1.8 %),
    # which keeps shrinking.
    assert gap[200:].max() < 0.03
    assert gap[-1] < 0.7 * gap[200]


@pytest.mark.parametrize("cls", [LuenbergerObserver, SlidingModeObserver])
def test_observer_converges_from_a_wrong_start_to_the_truth(cls, reference_dlc):
    """Issue 23: on the nominal stream above vy = 0 is within 0.1 m/s of the truth (max |true
    vy| 0.082). On the plant's 70 km/h DLC, its first lane change (3-9 s, true vy RMS 0.345
    m/s), 1 s after a 1 m/s wrong start: RMSE within 0.4 x the truth's RMS (measured 0.274
    luenberger, 0.271 sliding_mode; the right start 0.275 / 0.273; vy = 0: 1.0, vy x 2: 1.01,
    vy 0.5 s late: 1.56) and within 1.1 x the right start's + 0.02 x RMS."""
    from tests.estimators.checks import (
        DLC70_RUN,
        check_converges_from_wrong_start,
        dlc70_lane_change,
    )

    res = check_converges_from_wrong_start(cls, dlc70_lane_change(reference_dlc.stream(
        DLC70_RUN)), ratio=0.4)
    gap = res["gap"]
    # As on the nominal stream (measured 1.8 % / 1.7 %, the end 0.25 / 0.13 of that).
    assert gap[200:].max() < 0.03
    assert gap[-1] < 0.7 * gap[200]


def test_an_absurd_pole_factor_is_refused_before_any_work():
    """Issue 21: pole_factor = 1e6 tried to allocate 24 GiB of Euler sub-steps."""
    from estimators.validation import InvalidParameterError

    with pytest.raises(InvalidParameterError, match="pole_factor"):
        LuenbergerObserver(pole_factor=1e6).reset()
