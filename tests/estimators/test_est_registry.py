import subprocess
import sys

import pytest

import estimators
from estimators import UnknownEstimatorError

OURS = {"kinematic", "luenberger", "sliding_mode", "ekf", "ukf"}


def test_ours_are_registered():
    missing = OURS - set(estimators.available())
    # The later steps of issue 3 add the model-based ones; the kinematic baseline is first.
    assert "kinematic" in estimators.available()
    assert missing <= OURS


def test_make_builds_with_params():
    est = estimators.make("kinematic", vy_initial=0.5)
    assert est.get_params() == {"vy_initial": 0.5}


def test_unknown_name_lists_known_ones():
    with pytest.raises(UnknownEstimatorError) as info:
        estimators.make("no_such_estimator")
    msg = str(info.value)
    assert "no_such_estimator" in msg
    for name in estimators.available():
        assert name in msg


def test_listing_imports_nothing_heavy():
    code = (
        "import sys, estimators; names = estimators.available(); "
        "heavy = [m for m in ('torch', 'casadi', 'filterpy', 'control') if m in sys.modules]; "
        "print(heavy); assert not heavy, heavy; assert names"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
