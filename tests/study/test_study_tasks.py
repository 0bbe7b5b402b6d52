"""The study's unit of work (study.tasks.estimate_task)."""

from __future__ import annotations

import numpy as np
import pytest

import estimators.registry as registry
from study.tasks import EstimatorEntry, _step_loop, estimate_task
from tests.estimators.batch_streams import everything


@pytest.mark.parametrize("name", ["ekf", "linear_kf"])
def test_nis_of_the_compiled_run_equals_the_step_loop(name):
    # The task takes the NIS from run()'s per-sample diagnostics instead of stepping the
    # filter again: it must be the step loop's, sample by sample, on a stream with rest,
    # reversing, gated spikes, NaN bursts and guard rejections.
    stream = everything(seed=3)
    entry = EstimatorEntry(name, registry.get_class(name))
    res = estimate_task(entry, stream)
    assert res["error"] is None
    frame = res["frame"]
    loop = _step_loop(entry.build(), stream)
    assert len(frame) == len(stream)
    for col in ["vy", "vy_var", "nis", "nis_dof"]:
        np.testing.assert_allclose(frame[col].to_numpy(), loop[col].to_numpy(),
                                   rtol=0, atol=1e-9, equal_nan=True, err_msg=col)
    # The stream has steps with and without an update: both kinds of row are present.
    assert (loop["nis_dof"] == 0).any() and (loop["nis_dof"] > 0).any()
