"""LSTM data pipeline (NumPy only): windows per run, splits, normalization, configuration."""

import numpy as np
import pandas as pd
import pytest

from estimators.lstm.config import TrainConfig, resolve_channels
from estimators.lstm.windows import (
    Normalization,
    cut_windows,
    fit_normalization,
    split_windows,
)
from vehicle.channels import BASIC_NAMES, SENSOR_NAMES


def _samples(n_runs=6, n=50, seed=0):
    rng = np.random.default_rng(seed)
    frames = []
    for r in range(n_runs):
        f = pd.DataFrame(rng.standard_normal((n, len(SENSOR_NAMES))), columns=list(SENSOR_NAMES))
        f.insert(0, "t", np.arange(n) / 200.0)
        f.insert(0, "run_id", r)
        f["true_vy"] = rng.standard_normal(n)
        # Encode the run in a channel so a window that crosses runs is visible.
        f["gear"] = float(r)
        frames.append(f)
    # Shuffled rows: cutting must sort by run and time itself.
    return pd.concat(frames, ignore_index=True).sample(frac=1.0, random_state=1)


def test_windows_are_cut_per_run_and_never_cross_runs():
    data = cut_windows(_samples(), SENSOR_NAMES, seq_len=5)
    assert len(data.ends) == 6 * (50 - 4)
    w = data.windows(data.ends)
    gear = w[..., SENSOR_NAMES.index("gear")]
    assert w.shape == (len(data.ends), 5, 12)
    assert np.all(gear == gear[:, :1])  # every sample of a window from one run
    t_idx = data.run_of[data.ends[:, None] + data.offsets]
    assert np.all(t_idx == t_idx[:, :1])
    ordered = _samples().sort_values(["run_id", "t"])
    assert np.array_equal(data.y, ordered["true_vy"].to_numpy())  # target per sample, in order


def test_windows_refuse_non_finite_samples():
    s = _samples()
    s.iloc[3, 5] = np.nan
    with pytest.raises(ValueError, match="finite"):
        cut_windows(s, SENSOR_NAMES, 5)


def test_random_split_has_the_reference_fractions_and_is_seeded():
    data = cut_windows(_samples(n_runs=20, n=105), SENSOR_NAMES, seq_len=5)
    sp = split_windows(data, "random", 0.1, 0.1, seed=3)
    n = len(data.ends)
    assert len(sp.test) == round(0.1 * n)
    assert len(sp.val) == round(0.1 * (n - len(sp.test)))
    assert len(np.intersect1d(sp.train, sp.test)) == 0
    assert len(np.intersect1d(sp.train, sp.val)) == 0
    assert len(sp.train) + len(sp.val) + len(sp.test) == n
    again = split_windows(data, "random", 0.1, 0.1, seed=3)
    other = split_windows(data, "random", 0.1, 0.1, seed=4)
    assert np.array_equal(sp.test, again.test)
    assert not np.array_equal(sp.test, other.test)


def test_split_by_run_holds_whole_runs_out():
    data = cut_windows(_samples(n_runs=20), SENSOR_NAMES, seq_len=5)
    sp = split_windows(data, "run", 0.1, 0.1, seed=0)
    runs = {name: set(data.run_of[getattr(sp, name)]) for name in ("train", "val", "test")}
    assert runs["test"] == set(sp.test_runs) and len(sp.test_runs) == 2
    assert runs["val"] == set(sp.val_runs) and len(sp.val_runs) == 2
    assert not runs["test"] & runs["train"] and not runs["val"] & runs["train"]
    assert sp.summary()["kind"] == "run"


def test_normalization_is_fitted_on_the_training_windows_only():
    s = _samples(n_runs=20)
    data = cut_windows(s, SENSOR_NAMES, seq_len=5)
    sp = split_windows(data, "run", 0.1, 0.1, seed=0)
    before = fit_normalization(data, sp.train)
    s2 = s.copy()
    held_out = s2["run_id"].isin(sp.test_runs + sp.val_runs)
    s2.loc[held_out, "ay"] += 1000.0
    after = fit_normalization(cut_windows(s2, SENSOR_NAMES, 5), sp.train)
    assert np.array_equal(before.mean, after.mean) and np.array_equal(before.std, after.std)
    # and it does see the training windows
    s2.loc[~held_out, "ay"] += 1000.0
    moved = fit_normalization(cut_windows(s2, SENSOR_NAMES, 5), sp.train)
    assert moved.mean[SENSOR_NAMES.index("ay")] > before.mean[SENSOR_NAMES.index("ay")] + 900


def test_normalization_round_trips_and_guards_constant_channels():
    x = np.c_[np.ones(10), np.arange(10.0)]
    norm = Normalization.fit(x, ("throttle", "ay"))
    assert norm.std[0] == 1.0
    back = Normalization.from_json(norm.to_json(), ("throttle", "ay"))
    assert np.array_equal(back.mean, norm.mean) and np.array_equal(back.std, norm.std)
    bad = norm.to_json()
    bad["ay"]["std"] = 0.0
    with pytest.raises(ValueError, match="non-positive"):
        Normalization.from_json(bad, ("throttle", "ay"))


def test_channel_sets_and_config():
    assert resolve_channels("reference") == SENSOR_NAMES
    assert resolve_channels("basic") == BASIC_NAMES
    assert resolve_channels("ay, yaw_rate") == ("ay", "yaw_rate")
    with pytest.raises(ValueError, match="not sensor channels"):
        resolve_channels(("ay", "true_vy"))
    cfg = TrainConfig()
    assert (cfg.lr, cfg.betas, cfg.eps, cfg.batch_size, cfg.patience) == (
        1e-3, (0.9, 0.99), 1e-8, 32, 5)
    assert TrainConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(AttributeError):
        cfg.lr = 0.1  # type: ignore[misc]
    with pytest.raises(ValueError, match="split"):
        TrainConfig(split="by-day")  # type: ignore[arg-type]
