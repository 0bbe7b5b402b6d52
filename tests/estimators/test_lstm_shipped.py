"""The shipped checkpoints (``lstm``, ``lstm5``): provenance, conformance, no torch to run."""

import subprocess
import sys

import numpy as np
import pytest

import estimators
from estimators.lstm.checkpoint import read_metadata
from estimators.testing import check_estimator, synthetic_stream
from vehicle.channels import BASIC_NAMES, SENSOR_NAMES


# --- shipped checkpoints -------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "channels"), [("lstm", SENSOR_NAMES), ("lstm5", BASIC_NAMES)])
def test_shipped_checkpoints(name, channels):
    meta = read_metadata(name)
    assert tuple(meta["channels"]) == channels
    assert meta["seq_len"] == 5 and meta["hidden_size"] == 128
    assert meta["parameter_count"] == 80_513 - 4 * 128 * (12 - len(channels))
    assert meta["dataset"]["n_runs"] == 440  # the full reference training grid
    est = estimators.make(name)
    check_estimator(est)
    assert est.info()["parameter_count"] == meta["parameter_count"]
    stream = synthetic_stream(duration_s=1.0)
    ran = est.run(stream)["vy"].to_numpy()
    est.reset()
    looped = np.array([est.step(r)["vy"] for r in stream.to_dict("records")])
    assert np.max(np.abs(ran - looped)) < 1e-6


def test_listing_and_running_do_not_import_torch():
    code = ("import sys, estimators; names = estimators.available(); "
            "assert {'lstm', 'lstm5'} <= set(names); "
            "from estimators.testing import synthetic_stream; "
            "estimators.make('lstm').run(synthetic_stream(duration_s=0.2)); "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
