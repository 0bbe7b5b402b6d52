"""Consistency of the filters' vy variance on the plant's reference DLC records (issue 23): a
chi-square test of the mean NEES of vy per reference cell, the known failures marked.

A filter is consistent when ``E[(vy - vy_hat)^2 / var] = 1``. The errors of neighbouring
200 Hz samples are not independent: the test counts one independent term per
:data:`CORRELATION_S` of the scored record (the errors' correlation time on these records is
about a second), so the 95 % interval of a 19 s record is about [0.46, 1.74] rather than the
[0.97, 1.03] that 3,800 independent samples would give. Scored as the study scores: the
study's scorer (:func:`study.metrics.score`) after the 2 s warm-up.

The three dry cells (30, 50, 70 km/h on mu 1, the shared ``reference_dlc`` records) are
tested; the low-friction cells of the reference study are worse (NEES 23-26 for ekf_mu at
70 km/h on mu 0.3/0.5, reports/limit). ekf, ukf and ekf_mu are overconfident at 50 and
70 km/h, linear_kf at 70 (and underconfident at 30): those cases are strict xfails with the
measured value, so a fix that makes one pass fails the run until its mark is removed.
"""

from __future__ import annotations

import pytest

from estimators.registry import make
from study.metrics import chi2_mean_bounds, score

#: Seconds of record per independent NEES term.
CORRELATION_S = 1.0
WARM_UP_S = 2.0
SPEEDS_KMH = (30, 50, 70)
#: (estimator, speed) -> measured mean NEES of vy (2026-12-20), for the cases that fail today.
KNOWN_INCONSISTENT = {
    ("ekf", 50): 5.02, ("ekf", 70): 9.63,
    ("ukf", 50): 4.72, ("ukf", 70): 9.02,
    ("ekf_mu", 50): 4.56, ("ekf_mu", 70): 7.93,
    # Underconfident at 30 km/h (0.44 below the interval's 0.46), consistent at 50 (1.25),
    # overconfident at 70.
    ("linear_kf", 30): 0.44, ("linear_kf", 70): 4.13,
}


def _cases():
    for name in ("ekf", "ukf", "ekf_mu", "linear_kf"):
        for v in SPEEDS_KMH:
            known = KNOWN_INCONSISTENT.get((name, v))
            marks = [pytest.mark.xfail(strict=True, reason=f"known (issue 18): mean NEES "
                                       f"{known} at {v} km/h")] if known is not None else []
            yield pytest.param(name, v, marks=marks, id=f"{name}-{v}kmh")


def mean_nees_and_interval(name: str, stream) -> tuple[float, tuple[float, float]]:
    """Mean NEES of vy of estimator ``name`` on ``stream`` and its 95 % interval."""
    out = make(name).run(stream)
    t = stream["t"].to_numpy()
    m = score(t, stream["true_vy"].to_numpy(), stream["true_sideslip"].to_numpy(),
              out["vy"].to_numpy(), stream["true_vx"].to_numpy(),
              vy_var=out["vy_var"].to_numpy(), exclude_s=WARM_UP_S)
    n_eff = max(int((t[-1] - t[0] - WARM_UP_S) / CORRELATION_S), 1)
    return m["nees_mean"], chi2_mean_bounds(n_eff, float(n_eff))


@pytest.mark.parametrize("name, speed_kmh", list(_cases()))
def test_mean_nees_of_vy_is_within_its_chi_square_interval(reference_dlc, name, speed_kmh):
    nees, (lo, hi) = mean_nees_and_interval(name, reference_dlc.stream(
        SPEEDS_KMH.index(speed_kmh)))
    assert lo <= nees <= hi, f"{name} at {speed_kmh} km/h: mean NEES {nees:.3g} not in " \
                             f"[{lo:.3g}, {hi:.3g}]"


def test_the_interval_refuses_a_filter_whose_variance_is_wrong(reference_dlc):
    """The test can fail: the consistent case (ekf at 30 km/h, 1.42) with its variance scaled
    by 10 or 0.1 leaves the interval."""
    st = reference_dlc.stream(0)
    out = make("ekf").run(st)
    t = st["t"].to_numpy()
    nees, (lo, hi) = mean_nees_and_interval("ekf", st)
    assert lo <= nees <= hi
    for factor in (10.0, 0.1):
        m = score(t, st["true_vy"].to_numpy(), st["true_sideslip"].to_numpy(),
                  out["vy"].to_numpy(), st["true_vx"].to_numpy(),
                  vy_var=factor * out["vy_var"].to_numpy(), exclude_s=WARM_UP_S)
        assert not lo <= m["nees_mean"] <= hi, factor
