"""The shipped checkpoints (``lstm``, ``lstm5``): provenance, conformance, no torch to run;
the float32 inference paths against the float64 reference network on them."""

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import estimators
from estimators.lstm.checkpoint import read_metadata
from estimators.lstm.estimator import RUN_STEP_ATOL_M_S, LSTMEstimator
from estimators.lstm.inference import Float32Windows, matmul_one_thread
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


# --- float32 run and step against the float64 reference ------------------------------------------
#: Odd, and neither a multiple of the run's chunk (1024) nor of a BLAS row group: the last
#: chunk holds 3 samples, fewer than the 4 of the window tail it carries over.
N_ODD = 2051


def _gappy_stream(seed: int = 3) -> pd.DataFrame:
    stream = synthetic_stream(duration_s=N_ODD / 200 + 0.1, seed=seed).iloc[:N_ODD].copy()
    stream.loc[stream.index[:7], "ay"] = np.nan  # before the first reading: the training mean
    stream.loc[stream.index[2040:2050], "ay"] = np.nan  # a gap across the last chunk boundary
    stream.loc[stream.index[500], "vx"] = np.nan
    return stream


def _float64_reference(est: LSTMEstimator, stream: pd.DataFrame) -> np.ndarray:
    """vy [m/s] of every window through the float64 network (NumpyLSTM, equal to PyTorch),
    written independently of ``run``: held readings, first-sample padding, sideslip bound."""
    m = est.model_
    raw = (stream[list(m.channels)].ffill()
           .fillna(pd.Series(m.mean, index=list(m.channels))).to_numpy())
    xp = m.net.project((raw - m.mean) / m.std)
    xp = np.concatenate([np.repeat(xp[:1], m.seq_len - 1, axis=0), xp])
    vy = m.net.sliding(xp, m.seq_len)
    lim = np.abs(raw[:, m.channels.index("vx")]) * np.tan(np.radians(est.max_sideslip_deg))
    return np.clip(vy, -lim, lim)


@pytest.mark.parametrize("name", ["lstm", "lstm5"])
def test_float32_run_and_step_equal_the_float64_network(name):
    stream = _gappy_stream()
    est = estimators.make(name)
    ran = est.run(stream)["vy"].to_numpy()
    ref = _float64_reference(est, stream)
    est.reset()
    looped = np.array([est.step(r)["vy"] for r in stream.to_dict("records")])
    assert np.all(np.isfinite(ran)) and np.all(np.isfinite(looped))
    # The stated tolerance (the tags; the conformance check's), and float32 rounding: both
    # float32 paths are within 1e-5 of the output's scale of the float64 reference.
    assert est.tags.run_matches_step_atol == RUN_STEP_ATOL_M_S
    scale = np.max(np.abs(ref))
    for got in (ran, looped):
        err = np.max(np.abs(got - ref))
        assert err < RUN_STEP_ATOL_M_S and err < 1e-5 * scale
    assert np.max(np.abs(ran - looped)) < RUN_STEP_ATOL_M_S


def test_missing_readings_are_held_as_before():
    # NaN handling is unchanged: a gappy stream gives what its explicitly held copy gives.
    stream = _gappy_stream()
    est = LSTMEstimator("lstm")
    gappy = est.run(stream)["vy"].to_numpy()
    held = stream.copy()
    mean = pd.Series(est.model_.mean, index=list(est.model_.channels))
    held[list(mean.index)] = held[list(mean.index)].ffill().fillna(mean)
    assert held.notna().all().all()
    np.testing.assert_array_equal(gappy, est.run(held)["vy"].to_numpy())


def test_windows_pushed_in_pieces_equal_one_push():
    est = LSTMEstimator("lstm").reset()
    m = est.model_
    raw = synthetic_stream(duration_s=2.0, seed=8)[list(m.channels)].to_numpy()
    whole = Float32Windows(m.net, m.mean, m.std, m.seq_len, block=16)
    want = whole.push(raw)
    parts = Float32Windows(m.net, m.mean, m.std, m.seq_len, block=16)
    cuts = np.cumsum([1, 2, 3, 7, 16, 17, 100])  # shorter and longer than the tail and block
    got = np.concatenate([parts.push(piece) for piece in np.split(raw, cuts)])
    # Block shapes differ between the two (a 1-row piece is a matrix-vector product), so a
    # row may round in another order: float32 rounding over one window, as against float64
    # above; a sample lost or repeated at a piece's edge would move vy by far more.
    assert np.max(np.abs(got - want)) <= 1e-5 * np.max(np.abs(want))
    assert np.max(np.abs(parts.tail - whole.tail)) <= 1e-6 * np.max(np.abs(whole.tail))


def test_windows_refuse_bad_input():
    m = LSTMEstimator("lstm5").reset().model_
    with pytest.raises(ValueError, match=r"block must be an int >= 1 \[samples\], got 0"):
        Float32Windows(m.net, m.mean, m.std, m.seq_len, block=0)
    w = Float32Windows(m.net, m.mean, m.std, m.seq_len)
    with pytest.raises(ValueError, match="no sample pushed yet"):
        _ = w.tail
    with pytest.raises(ValueError, match=r"raw must have shape \(m, 5\), got \(3, 12\)"):
        w.push(np.zeros((3, 12)))


@pytest.mark.parametrize(("m", "k", "n"), [(2051, 128, 512), (37, 12, 512), (2051, 64, None)])
def test_one_thread_matmul_is_the_matrix_product(m, k, n):
    rng = np.random.default_rng(m + k)
    x = rng.normal(size=(m, k)).astype(np.float32)
    w = rng.normal(size=(k, n) if n else (k,)).astype(np.float32)
    out = np.empty((m, n) if n else (m,), np.float32)
    want = x.astype(np.float64) @ w.astype(np.float64)
    matmul_one_thread(x, w, out)
    # float32 sums of k products: a few ulp of the largest partial sums.
    assert np.max(np.abs(out - want)) <= 1e-5 * np.max(np.abs(want))
