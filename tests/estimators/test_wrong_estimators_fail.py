"""Issue 23's done-when: a deliberately broken estimator fails the robustness checks.

Three wrong estimators (``tests/estimators/wrong.py``: a real estimator whose vy is replaced
by 0, doubled, or delayed by 0.5 s = 100 samples at 200 Hz) go through the check of each
category the robustness tests use (``tests/estimators/checks.py``), with the same bounds, on
streams kept short: gaps, convergence from a wrong start, recovery after rest, faults,
adaptive noise, the CarMaker log. Each must fail every category on its truth comparison (the
assertion message names the truth); the unwrapped estimator must pass them all.

Measured (RMSE / RMS of the true vy; right / vy = 0 / vy x 2 / vy 0.5 s late): gaps (ekf, 70
km/h DLC, bound 0.35) 0.269 / 1.0 / 1.004 / 1.63; convergence (luenberger, the DLC's first lane
change, 0.4) 0.274 / 1.0 / 1.01 / 1.56; rest (ekf, 10 s rest then launch, 0.05) 0.0046 / 1.0 /
1.0 / 1.12; faults (ekf, dropouts on the DLC, 0.35) 0.242 / 1.0 / 1.06 / 1.58; adaptation
(ekf_mu, the DLC with ay + N(0, 4^2), 0.35) 0.272 / 1.0 / 1.05 / 1.57; CarMaker log (ekf,
lane change 0.25 and turn 0.1) 0.157 and 0.050 / 1.0 and 1.0 / 0.795 and 0.913 / 0.641 and
0.304.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import estimators
from estimators.testing import check_estimator
from tests.estimators import checks
from tests.estimators.faults import FAULTS
from tests.estimators.robust_streams import VEHICLE, rest_then_launch
from tests.estimators.wrong import MODES, WrongVy, wrong

CM_VEHICLE = str(checks.CARMAKER_ESTIMATOR_VEHICLE)


@pytest.fixture(scope="module")
def dlc70(reference_dlc):
    return reference_dlc.stream(checks.DLC70_RUN)


@pytest.fixture(scope="module")
def short_launch():
    """10 s at rest, then the launch (10 s): the standstill tests' stream, shortened."""
    return rest_then_launch(seed=0, rest_s=10.0, drive_s=10.0)


def _told():
    from estimators.noise import load_noise

    n = load_noise("ekf")
    return {"measurement_std": (n.yaw_rate_std_rad_s, float(np.hypot(4.0, n.ay_std_m_s2)),
                                n.vx_std_m_s), "adaptive": False}


#: Category -> (estimator, its fixed parameters, the check run with a factory).
CATEGORIES = {
    "gaps": ("ekf", {}, lambda make, s: checks.check_gaps(
        make, s["dlc70"], checks.DLC70_GAPS_S, ratio=0.35, clean_factor=1.2)),
    "convergence": ("luenberger", {}, lambda make, s: checks.check_converges_from_wrong_start(
        make, checks.dlc70_lane_change(s["dlc70"]), ratio=0.4)),
    "rest": ("ekf", {"vehicle": VEHICLE}, lambda make, s: checks.check_recovers_after_rest(
        make, s["short_launch"], 10.0, ratio=0.05, rest_bound_m_s=0.1)),
    "faults": ("ekf", {}, lambda make, s: checks.check_fault(
        make, s["dlc70"], FAULTS["dropouts"], ratio=0.35)),
    "adaptation": ("ekf_mu", {}, lambda make, s: checks.check_adaptation(
        make, checks.dlc70_noisy_ay(s["dlc70"]), adaptive={}, told=_told(), told_factor=1.15,
        ratio=0.35, converged_by_s=10.0)),
    "carmaker_log": ("ekf", {"vehicle": CM_VEHICLE},
                     lambda make, s: checks.check_carmaker_log(make)),
}


@pytest.fixture()
def streams(request):
    """The streams the checks read, built only where a category needs them."""
    return {name: request.getfixturevalue(name) for name in ("dlc70", "short_launch")}


@pytest.mark.parametrize("category", list(CATEGORIES))
def test_the_right_estimator_passes(category, streams):
    name, fixed, check = CATEGORIES[category]
    check(functools.partial(estimators.make, name, **fixed), streams)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("category", list(CATEGORIES))
def test_a_wrong_estimator_fails(category, mode, streams):
    name, fixed, check = CATEGORIES[category]
    with pytest.raises(AssertionError, match="truth"):
        check(wrong(name, mode, **fixed), streams)


@pytest.mark.parametrize("mode", MODES)
def test_the_wrong_estimator_is_what_it_says(mode, dlc70):
    """vy = 0, vy x 2, vy of 0.5 s (100 samples) earlier; ``run`` equals the ``step`` loop,
    also across time gaps; the wrapped estimator's state is reachable."""
    stream = checks.drop_intervals(dlc70.iloc[:1200], [(2.0, 2.3)])
    est = WrongVy(estimator="ekf", mode=mode)
    ran = est.run(stream)["vy"].to_numpy()
    right = estimators.make("ekf").run(stream)["vy"].to_numpy()
    est.reset()
    looped = np.array([est.step(rec)["vy"] for rec in stream.to_dict("records")])
    np.testing.assert_array_equal(ran, looped)
    assert est.carry_ is est.inner_.carry_ and est.events_ == est.inner_.events_
    if mode == "zero":
        assert np.all(ran == 0.0)
    elif mode == "scale":
        np.testing.assert_array_equal(ran, 2.0 * right)
    else:
        t = stream["t"].to_numpy()
        k = 300  # before the gap: 100 samples back
        assert ran[k] == right[k - 100] and np.all(ran[t < t[0] + 0.5] == 0.0)
        after = int(np.searchsorted(t, 2.3)) + 10  # after it: the last sample 0.5 s back
        back = int(np.searchsorted(t, t[after] - 0.5, side="right")) - 1
        assert ran[after] == right[back] and t[after] - t[back] >= 0.5


@pytest.mark.parametrize("mode", MODES)
def test_the_wrong_estimator_conforms_to_the_interface(mode):
    """The full conformance check (1.8 s per mode with the compiled EKF cached; 40-70 s the
    first time on a loaded VM, when the EKF's compiled step is built)."""
    check_estimator(WrongVy(estimator="ekf", mode=mode))
