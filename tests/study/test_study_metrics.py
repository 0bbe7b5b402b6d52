"""Metric functions against values computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from study import metrics as m

TRUTH = np.array([0.0, 1.0, 2.0, -1.0])
EST = np.array([0.5, 1.0, 1.0, -2.0])  # errors 0.5, 0, -1, -1


def test_rmse_mae_max_by_hand():
    # squares 0.25, 0, 1, 1 -> mean 0.5625
    assert m.rmse(TRUTH, EST) == pytest.approx(math.sqrt(2.25 / 4))
    assert m.mae(TRUTH, EST) == pytest.approx(2.5 / 4)
    assert m.max_abs_error(TRUTH, EST) == pytest.approx(1.0)


def test_nrmse_by_hand():
    # RMS of truth = sqrt((0 + 1 + 4 + 1) / 4) = sqrt(1.5)
    assert m.nrmse(TRUTH, EST) == pytest.approx(math.sqrt(0.5625) / math.sqrt(1.5))
    assert m.nrmse(np.zeros(3), np.zeros(3)) == 0.0
    assert m.nrmse(np.zeros(3), np.ones(3)) == math.inf


def test_sideslip_rmse_in_degrees():
    vx = np.array([10.0, 10.0])
    true_beta = np.array([0.0, math.atan2(1.0, 10.0)])
    vy = np.array([1.0, 1.0])  # first sample wrong by atan(0.1), second right
    expected = math.degrees(math.sqrt(math.atan2(1.0, 10.0) ** 2 / 2))
    assert m.sideslip_rmse_deg(true_beta, vy, vx) == pytest.approx(expected)


def test_sideslip_error_is_an_angle_difference_when_reversing():
    # Backing up with a tiny leftward and rightward slide: the true sideslip sits just below
    # +180 deg and the estimate just above -180 deg; they differ by 1 deg, not 359 deg.
    vx = np.array([-1.5, -1.5])
    true_beta = np.radians([179.5, -179.5])
    vy = 1.5 * np.tan(np.radians([0.5, -0.5]))  # atan2(vy, -1.5) = +179.5 and -179.5 deg
    assert m.sideslip_rmse_deg(true_beta, vy, vx) == pytest.approx(0.0, abs=1e-9)
    # The mirrored estimate: -179.5 and +179.5 deg, each 1 deg off across the +-180 seam.
    assert m.sideslip_rmse_deg(true_beta, -vy, vx) == pytest.approx(1.0)


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="1-D arrays"):
        m.rmse(np.zeros(3), np.zeros(4))


def test_nees_by_hand():
    var = np.array([0.25, 1.0, 1.0, 0.25])
    out = m.nees_summary(TRUTH, EST, var)
    # e^2/var: 1, 0, 1, 4 -> mean 1.5; above chi2(1) 95 % point 3.841: one of four
    assert out["nees_mean"] == pytest.approx(1.5)
    assert out["nees_frac_above"] == pytest.approx(0.25)
    assert out["nees_bound_lo"] == pytest.approx(chi2.ppf(0.025, 4) / 4)
    assert out["nees_bound_hi"] == pytest.approx(chi2.ppf(0.975, 4) / 4)
    assert out["nees_bound_lo"] < 1.0 < out["nees_bound_hi"]


def test_nis_skips_unmeasured_samples_and_uses_their_dof():
    nis = np.array([2.0, 0.0, 9.0, 1.0])
    dof = np.array([3, 0, 3, 2])
    out = m.nis_summary(nis, dof)
    assert out["nis_mean"] == pytest.approx(4.0)  # (2 + 9 + 1) / 3
    assert out["nis_dof_mean"] == pytest.approx(8 / 3)
    assert out["nis_frac_above"] == pytest.approx(1 / 3)  # 9 > chi2.ppf(.95, 3) = 7.81
    assert out["nis_bound_hi"] == pytest.approx(chi2.ppf(0.975, 8) / 3)


def test_chi2_bounds_of_a_large_consistent_sample_contain_its_mean():
    rng = np.random.default_rng(0)
    x = rng.standard_normal(20000)
    out = m.nees_summary(x, np.zeros_like(x), np.ones_like(x))
    assert out["nees_bound_lo"] < out["nees_mean"] < out["nees_bound_hi"]
    assert out["nees_frac_above"] == pytest.approx(0.05, abs=0.01)
    # an overconfident filter (variance 4x too small) falls outside
    bad = m.nees_summary(x, np.zeros_like(x), np.full_like(x, 0.25))
    assert bad["nees_mean"] > bad["nees_bound_hi"]


def test_score_applies_the_warmup():
    t = np.arange(6) * 0.5  # 0 .. 2.5 s
    true_vy = np.zeros(6)
    vy = np.array([10.0, 10.0, 0.1, -0.1, 0.1, -0.1])  # large start-up error in the first 1 s
    vx = np.full(6, 10.0)
    full = m.score(t, true_vy, np.zeros(6), vy, vx)
    cut = m.score(t, true_vy, np.zeros(6), vy, vx, exclude_s=1.0)
    assert cut["n_samples"] == 4
    assert cut["rmse_vy"] == pytest.approx(0.1)
    assert cut["max_abs_error_vy"] == pytest.approx(0.1)
    assert full["rmse_vy"] > 5.0
    assert "nees_mean" not in cut
    with pytest.raises(ValueError, match="warm-up"):
        m.score(t, true_vy, np.zeros(6), vy, vx, exclude_s=10.0)


def test_every_metric_of_score_is_declared():
    t = np.arange(4) * 0.1
    out = m.score(t, TRUTH, np.zeros(4), EST, np.full(4, 10.0), vy_var=np.ones(4),
                  nis=np.ones(4), nis_dof=np.full(4, 3))
    assert set(out) <= set(m.METRIC_INFO)
    assert {"nees_mean", "nis_mean", "rmse_sideslip_deg"} <= set(out)


def test_speed_gate_leaves_out_standstill_and_reports_the_drift_there():
    # 2 s at rest (the estimate drifts to -3 m/s, the sideslip is undefined), then 2 s at
    # 10 m/s with a constant 0.1 m/s error.
    t = np.arange(8) * 0.5
    speed = np.array([0.0, 0.01, -0.01, 1.0, 10.0, 10.0, 10.0, 10.0])  # m/s
    true_vy = np.array([0.0, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.2])
    vy = np.array([-1.0, -2.0, -3.0, -0.5, 0.3, 0.3, 0.3, 0.3])
    sideslip = np.arctan2(true_vy, np.maximum(np.abs(speed), 1e-9))
    gated = m.score(t, true_vy, sideslip, vy, speed, speed_m_s=speed, min_speed_m_s=5 / 3.6)
    assert gated["n_samples"] == 4
    assert gated["rmse_vy"] == pytest.approx(0.1)
    assert gated["max_abs_vy_below_gate"] == pytest.approx(3.0)
    want = np.degrees(np.arctan2(0.3, 10.0) - np.arctan2(0.2, 10.0))
    assert gated["rmse_sideslip_deg"] == pytest.approx(want)
    # No gate: every sample, and the standstill error dominates.
    open_ = m.score(t, true_vy, sideslip, vy, speed)
    assert open_["n_samples"] == 8 and open_["rmse_vy"] > 1.0
    assert math.isnan(open_["max_abs_vy_below_gate"])
    # A record that never moves cannot be scored: a one-line error, not NaN metrics.
    with pytest.raises(ValueError, match="speed gate of 5 km/h leaves no sample"):
        m.score(t[:3], true_vy[:3], sideslip[:3], vy[:3], speed[:3], speed_m_s=speed[:3],
                min_speed_m_s=5 / 3.6)


def test_nis_threshold_per_sample_dof_matches_scipy_sample_by_sample():
    # The 95 % point is looked up once per distinct dof; the fraction is the one of the
    # per-sample quantiles, on a record whose dof changes (a channel drops out now and then).
    rng = np.random.default_rng(4)
    dof = rng.choice([1, 2, 3, 5], size=500)
    nis = rng.chisquare(dof) * 1.3
    want = np.mean(nis > np.array([chi2.ppf(0.95, d) for d in dof]))
    assert m.nis_summary(nis, dof)["nis_frac_above"] == want
    assert 0.05 < want < 0.5


def test_score_all_labels_every_estimate_row_and_skips_failures():
    import types

    import pandas as pd

    from study.config import ScoringPolicy, WarmupPolicy
    from study.scoring import score_all, truth_table

    t = np.arange(0.0, 4.0, 0.005)
    samples = pd.DataFrame({"t": t, "true_vy": 0.1 * np.sin(t), "true_vx": np.full(t.size, 20.0),
                            "vx": np.full(t.size, 20.0)})
    truths = {c: truth_table(samples) for c in ("a", "b")}
    cells = pd.DataFrame({"cell": ["a", "b"], "speed_kmh": [72.0, 72.0], "mu": [1.0, 0.5]})
    entries = [types.SimpleNamespace(name="one"), types.SimpleNamespace(name="two")]
    frame = pd.DataFrame({"t": t, "vy": 0.1 * np.sin(t) + 0.01})
    with_var = frame.assign(vy_var=np.full(t.size, 1e-4))
    ok = {"error": None, "us_per_step": 1.0}
    done = {("one", "a"): ok | {"frame": frame}, ("one", "b"): ok | {"frame": with_var},
            ("two", "a"): {"frame": None, "us_per_step": math.nan, "error": "boom"},
            ("two", "b"): ok | {"frame": frame.assign(vy=frame["vy"] + 0.01)}}
    _, est, failures = score_all(entries, cells, done, truths, WarmupPolicy(), ScoringPolicy())
    assert list(failures[["estimator", "cell"]].itertuples(index=False, name=None)) == [
        ("two", "a")]
    assert list(est.columns) == ["estimator", "cell", "t", "vy", "vy_var"]
    want = pd.concat([frame.assign(estimator="one", cell="a"),
                      with_var.assign(estimator="one", cell="b"),
                      frame.assign(vy=frame["vy"] + 0.01, estimator="two", cell="b")],
                     ignore_index=True)
    pd.testing.assert_frame_equal(est, want[list(est.columns)])
