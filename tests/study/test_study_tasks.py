"""The study's unit of work (study.tasks.estimate_task)."""

from __future__ import annotations

import numpy as np
import pytest

import estimators.registry as registry
from study.tasks import EstimatorEntry, estimate_task
from tests.estimators.batch_streams import everything, step_loop


@pytest.mark.parametrize("name", ["ekf", "linear_kf"])
def test_nis_of_the_task_equals_the_step_loop(name):
    # The task takes the NIS from run()'s diagnostic columns: it must be the step loop's,
    # sample by sample, on a stream with rest, reversing, gated spikes, NaN bursts and guard
    # rejections.
    stream = everything(seed=3)
    entry = EstimatorEntry(name, registry.get_class(name))
    res = estimate_task(entry, stream)
    assert res["error"] is None
    frame = res["frame"]
    est = entry.build()
    nis: list = []
    outputs = step_loop(est, stream, nis)
    loop = dict(zip(est.outputs, outputs.T, strict=True))
    loop["nis"], loop["nis_dof"] = np.array(nis).T
    assert len(frame) == len(stream)
    for col in ["vy", "vy_var", "nis", "nis_dof"]:
        np.testing.assert_array_equal(frame[col].to_numpy(), loop[col], err_msg=col)
    # The stream has steps with and without an update: both kinds of row are present.
    assert (loop["nis_dof"] == 0).any() and (loop["nis_dof"] > 0).any()


@pytest.mark.parametrize("name", ["ekf", "luenberger"])
def test_streams_of_one_task_get_the_estimates_of_one_task_each(name):
    # One instance serves a chunk's streams one after the other (one warm-up): each estimate,
    # its NIS and provenance must be what a task of its own gives, whatever ran before it.
    from study.tasks import estimate_streams

    streams = [everything(seed=s) for s in (1, 2, 1)]
    entry = EstimatorEntry(name, registry.get_class(name))
    together = estimate_streams(entry, streams)
    assert len(together) == len(streams)
    for stream, res in zip(streams, together, strict=True):
        alone = estimate_task(entry, stream)
        assert res["error"] is None and alone["error"] is None
        assert list(res["frame"].columns) == list(alone["frame"].columns)
        np.testing.assert_array_equal(res["frame"].to_numpy(), alone["frame"].to_numpy())
        assert res["provenance"] == alone["provenance"]
    # The same stream twice (first and last) gives the same estimate: nothing carried over.
    np.testing.assert_array_equal(together[0]["frame"].to_numpy(),
                                  together[2]["frame"].to_numpy())


def test_a_failing_stream_does_not_stop_the_others():
    from study.tasks import estimate_streams

    good = everything(seed=4)
    bad = good.drop(columns=["yaw_rate"])  # a required channel missing
    entry = EstimatorEntry("ekf", registry.get_class("ekf"))
    res = estimate_streams(entry, [good, bad, good])
    assert res[0]["error"] is None and res[2]["error"] is None
    assert "yaw_rate" in res[1]["error"] and res[1]["frame"] is None
    np.testing.assert_array_equal(res[0]["frame"].to_numpy(), res[2]["frame"].to_numpy())
