"""Learned window estimators (issue 11): architectures, mirror symmetry, streaming, checkpoints,
the run-level training protocol and the variance head."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from estimators.learned import checkpoint as ckpt_mod
from estimators.learned.estimator import WindowNetEstimator
from estimators.learned.features import PARITY, FeatureSpec, fit_mirror_normalization
from estimators.learned.networks import KINDS, ArchSpec, NumpyNet, parameter_count
from estimators.learned.train import LearnedTrainConfig, load_config, prepare, train
from vehicle.config import ConfigError

torch = pytest.importorskip("torch")
from estimators.learned.torch_nets import WindowNet, to_numpy  # noqa: E402

pytestmark = pytest.mark.torch

DECIMATED = (40, 35, 30, 25, 20, 15, 10, 5, 0)
ARCHS = {"ffn": dict(hidden=8, layers=2), "tdnn": dict(hidden=6, layers=2, kernel=3),
         "gru": dict(hidden=6), "tcn": dict(hidden=6, layers=3, kernel=2)}


def _stream(n: int = 600, seed: int = 0, vx: float = 15.0) -> pd.DataFrame:
    """A smooth random manoeuvre on the five portable channels (200 Hz)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.005
    phase = rng.uniform(0, 2 * np.pi, 3)
    steer = 0.3 * np.sin(2 * np.pi * 0.7 * t + phase[0]) + 0.1 * np.sin(2 * np.pi * 1.9 * t
                                                                         + phase[1])
    r = 0.4 * steer + 0.01 * rng.normal(size=n)
    ay = r * vx + 0.05 * rng.normal(size=n)
    ax = 0.2 * np.sin(2 * np.pi * 0.3 * t + phase[2])
    return pd.DataFrame({"t": t, "steering_wheel_angle": steer, "ax": ax, "ay": ay,
                         "yaw_rate": r, "vx": np.full(n, vx) + 0.1 * ax})


def _mirror(stream: pd.DataFrame) -> pd.DataFrame:
    m = stream.copy()
    for c in stream.columns:
        if PARITY.get(c) == -1:
            m[c] = -m[c]
    return m


def _random_checkpoint(path, kind: str = "ffn", physics: str | None = None,
                       taps=DECIMATED, seed: int = 0):
    """A checkpoint with random (untrained) weights: symmetry and streaming hold for any."""
    spec = FeatureSpec(physics=physics, taps=taps)
    arch = ArchSpec(kind, len(spec.names), len(spec.taps), **ARCHS[kind])
    torch.manual_seed(seed)
    net = WindowNet(arch)
    with torch.no_grad():  # a visible variance head (the init keeps it near 0)
        net.out.weight[1].normal_(0, 0.5)
    x = pd.concat([_stream(seed=s) for s in range(3)])
    from estimators.learned.features import feature_rows

    feats = feature_rows(spec, x[list(spec.channels)].to_numpy(),
                         np.zeros((len(x), 2)) if physics else None)
    norm = fit_mirror_normalization(feats, spec.names)
    return ckpt_mod.save(path, arch, spec, norm, 0.2, to_numpy(net),
                         {"dataset": {"hash": "test"}, "split": {"kind": "run"}})


# --- architectures ------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_numpy_forward_equals_torch(kind):
    """The NumPy inference path is the trained network (to float32 rounding)."""
    arch = ArchSpec(kind, 7, len(DECIMATED), **ARCHS[kind])
    torch.manual_seed(1)
    net = WindowNet(arch)
    x = np.random.default_rng(2).normal(size=(5, arch.n_taps, arch.n_features))
    with torch.no_grad():
        want = net(torch.as_tensor(x, dtype=torch.float32)).numpy()
    got = NumpyNet(arch, to_numpy(net))(x)
    assert got.shape == (5, 2)
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-5)
    assert parameter_count(arch) == sum(p.numel() for p in net.parameters())


def test_arch_rejects_too_short_windows():
    with pytest.raises(ValueError, match="receptive field"):
        ArchSpec("tcn", 5, 4, hidden=4, layers=3, kernel=3)
    with pytest.raises(ValueError, match="n_taps"):
        ArchSpec("ffn", 5, 0)


def test_numpy_net_names_a_bad_weight():
    arch = ArchSpec("ffn", 3, 2, hidden=4, layers=1)
    w = {k: np.zeros(s) for k, s in
         {"l0.weight": (4, 6), "l0.bias": (4,), "out.weight": (2, 4), "out.bias": (2,)}.items()}
    w["l0.bias"] = np.zeros(5)
    with pytest.raises(ValueError, match=r"l0\.bias: shape \(5,\)"):
        NumpyNet(arch, w)


# --- the estimator ------------------------------------------------------------------------------
@pytest.mark.parametrize("kind,physics", [("ffn", None), ("gru", None), ("tcn", "kinematic"),
                                          ("tdnn", None)])
def test_mirror_symmetry_is_exact(tmp_path, kind, physics):
    """Mirrored manoeuvre: vy flips sign, vy_var is unchanged, for any weights (built in)."""
    _random_checkpoint(tmp_path / "m", kind, physics)
    est = WindowNetEstimator(tmp_path / "m")
    s = _stream(seed=5)
    a, b = est.run(s), est.run(_mirror(s))
    assert np.std(a["vy"]) > 1e-3  # not trivially zero
    np.testing.assert_allclose(b["vy"], -a["vy"], atol=1e-12)
    np.testing.assert_allclose(b["vy_var"], a["vy_var"], rtol=1e-12)
    assert np.all(a["vy_var"] > 0)


def test_straight_running_gives_zero_vy(tmp_path):
    """No lateral excitation (every odd feature 0): vy = 0 exactly, by symmetry."""
    _random_checkpoint(tmp_path / "m", "ffn", "kinematic")
    s = _stream()
    for c in ("steering_wheel_angle", "ay", "yaw_rate"):
        s[c] = 0.0
    out = WindowNetEstimator(tmp_path / "m").run(s)
    assert np.max(np.abs(out["vy"])) < 1e-14


@pytest.mark.parametrize("kind,physics", [("ffn", "kinematic"), ("gru", None)])
def test_run_equals_step_loop_and_step_continues(tmp_path, kind, physics):
    _random_checkpoint(tmp_path / "m", kind, physics)
    s = _stream(n=300)
    full = WindowNetEstimator(tmp_path / "m").run(s)
    est = WindowNetEstimator(tmp_path / "m")
    head = est.run(s.iloc[:200])
    tail = [est.step(row) for row in s.iloc[200:].to_dict("records")]
    np.testing.assert_allclose(head["vy"], full["vy"][:200], atol=1e-12)
    np.testing.assert_allclose([r["vy"] for r in tail], full["vy"][200:], atol=1e-12)
    np.testing.assert_allclose([r["vy_var"] for r in tail], full["vy_var"][200:], rtol=1e-10)


def test_missing_channel_holds_last_value(tmp_path):
    """A NaN reading is 'no measurement': the same as repeating the previous reading."""
    _random_checkpoint(tmp_path / "m", "ffn", "kinematic")
    s = _stream(n=300)
    gap = s.copy()
    gap.loc[100:120, "ay"] = np.nan
    held = s.copy()
    held.loc[100:120, "ay"] = s.loc[99, "ay"]
    est = WindowNetEstimator(tmp_path / "m")
    np.testing.assert_allclose(est.run(gap)["vy"], est.run(held)["vy"], atol=1e-13)


def test_check_estimator_passes(tmp_path):
    from estimators.testing import check_estimator

    _random_checkpoint(tmp_path / "m", "ffn", "kinematic")
    check_estimator(WindowNetEstimator(tmp_path / "m"))


# --- checkpoints --------------------------------------------------------------------------------
def test_checkpoint_refuses_altered_weights(tmp_path):
    w_path = _random_checkpoint(tmp_path / "m")
    data = bytearray(w_path.read_bytes())
    data[-3] ^= 0xFF
    w_path.write_bytes(bytes(data))
    with pytest.raises(ckpt_mod.LearnedCheckpointError, match="SHA-256"):
        ckpt_mod.load(tmp_path / "m")


def test_checkpoint_refuses_inconsistent_metadata(tmp_path):
    _random_checkpoint(tmp_path / "m")
    meta_path = tmp_path / "m.json"
    meta = json.loads(meta_path.read_text())
    meta["features"]["taps"] = [5, 0]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ckpt_mod.LearnedCheckpointError, match="integrity SHA-256"):
        ckpt_mod.load(tmp_path / "m")
    # Sealed again (as a tool that rewrites it would): the structure is still checked.
    meta["integrity_sha256"] = ckpt_mod.integrity_digest(meta)
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ckpt_mod.LearnedCheckpointError, match="window shape"):
        ckpt_mod.load(tmp_path / "m")


# --- configuration ------------------------------------------------------------------------------
def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="kind: expected one of"):
        load_config("hybrid", kind="lstm")
    with pytest.raises(ConfigError, match=r"budget_s: expected > 0 and <= 604800.0 \[s\], got -1"):
        load_config("hybrid", budget_s=-1.0)
    with pytest.raises(ConfigError, match="not found"):
        load_config("no_such_config")


@pytest.mark.parametrize("name", ["hybrid", "hybrid_ekf", "hybrid_ekf_lib", "ffn",
                                  "portable_steer", "portable_kin", "gru", "tcn", "tdnn"])
def test_shipped_configs_load(name):
    cfg = load_config(name)
    assert cfg.arch().n_taps == len(cfg.taps)


# --- protocol -----------------------------------------------------------------------------------
def _dataset(n_runs: int, seed: int = 0, n: int = 400) -> pd.DataFrame:
    """Synthetic runs: vy = 0.05 ay + noise whose sigma is 0.01 m/s at 10 m/s, 0.05 at 30."""
    frames = []
    rng = np.random.default_rng([seed, 99])
    for k in range(n_runs):
        vx = 10.0 if k % 2 == 0 else 30.0
        s = _stream(n=n, seed=seed * 1000 + k, vx=vx)
        sigma = 0.01 if vx == 10.0 else 0.05
        s["true_vy"] = 0.05 * s["ay"] + sigma * rng.normal(size=n)
        s["run_id"] = k
        frames.append(s)
    return pd.concat(frames, ignore_index=True)


def _tiny_config(**kw) -> LearnedTrainConfig:
    base = dict(kind="ffn", hidden=8, layers=1, taps=(10, 5, 0), stride=2, batch_size=64,
                lr=3e-3, patience=4, max_epochs=40, budget_s=20.0, test_fraction=0.2,
                val_fraction=0.2, seed=3)
    base.update(kw)
    return LearnedTrainConfig(**base)


def test_split_is_by_run():
    prep = prepare(_dataset(10), _tiny_config())
    runs = {name: set(prep.run_of[getattr(prep, name)]) for name in ("train", "val", "test")}
    assert runs["train"] and runs["val"] and runs["test"]
    assert not (runs["train"] & runs["test"]) and not (runs["train"] & runs["val"])
    assert not (runs["val"] & runs["test"])
    assert set(prep.split.test_runs) == runs["test"]


def test_training_learns_mean_and_noise_level(tmp_path):
    """On held-out streams the mean is close to 0.05 ay and vy_var follows the noise: its ratio
    between 30 and 10 m/s runs is near the true (0.05 / 0.01)^2 = 25, not 1."""
    config = _tiny_config()
    weights, prov, prep = train(_dataset(12), config, dataset_hash="synthetic")
    ckpt_mod.save(tmp_path / "m", config.arch(), config.features(), prep.norm,
                  prep.target_scale_m_s, weights, prov)
    assert prov["split"]["kind"] == "run" and prov["epochs"]["stopped_by"] in (
        "patience", "max_epochs", "budget")
    est = WindowNetEstimator(tmp_path / "m")
    var, err = {}, {}
    for vx in (10.0, 30.0):
        s = _stream(n=400, seed=777, vx=vx)
        out = est.run(s)
        err[vx] = float(np.sqrt(np.mean((out["vy"] - 0.05 * s["ay"]) ** 2)))
        var[vx] = float(np.median(out["vy_var"]))
    signal = float(np.sqrt(np.mean((0.05 * _stream(n=400, seed=777, vx=30.0)["ay"]) ** 2)))
    assert err[30.0] < 0.3 * signal
    assert 8.0 < var[30.0] / var[10.0] < 80.0
    # the variance is calibrated to within a factor 2 of the noise it was trained on
    assert 0.5 < math.sqrt(var[30.0]) / 0.05 < 2.0


def test_resumed_training_equals_uninterrupted(tmp_path):
    data = _dataset(10, n=200)
    w_full, prov_full, _ = train(data, _tiny_config(max_epochs=6, patience=50),
                                 dataset_hash="d")
    work = tmp_path / "work"
    train(data, _tiny_config(max_epochs=3, patience=50), dataset_hash="d", work_dir=work)
    w_res, prov_res, _ = train(data, _tiny_config(max_epochs=6, patience=50),
                               dataset_hash="d", work_dir=work)
    assert prov_res["epochs"]["run"] == 6
    for k in w_full:
        np.testing.assert_array_equal(w_res[k], w_full[k])
    assert [h["val_mse"] for h in prov_res["history"]] == [h["val_mse"]
                                                          for h in prov_full["history"]]


def test_resume_refuses_other_dataset(tmp_path):
    from estimators.lstm.train import TrainingError

    data = _dataset(10, n=200)
    train(data, _tiny_config(max_epochs=1), dataset_hash="a", work_dir=tmp_path)
    with pytest.raises(TrainingError, match="another training"):
        train(data, _tiny_config(max_epochs=1), dataset_hash="b", work_dir=tmp_path)


# --- features -----------------------------------------------------------------------------------
def test_innovation_and_exclude_features():
    """yaw_rate_innovation = measured - physics yaw rate; excluded features are computed but
    not given to the network; a feature that does not exist cannot be excluded."""
    from estimators.learned.features import feature_rows

    spec = FeatureSpec(physics="luenberger", innovation=True,
                       exclude=("steering_wheel_angle", "ax"))
    assert spec.names == ("ay", "yaw_rate", "vx", "vy_rate_kinematic", "vy_physics",
                          "yaw_rate_innovation")
    z = np.array([[0.1, 0.2, 3.0, 0.25, 10.0]])  # swa, ax, ay, r, vx
    row = feature_rows(spec, z, np.array([[0.05, 0.2]]))[0]
    np.testing.assert_allclose(row, [3.0, 0.25, 10.0, 3.0 - 2.5, 0.05, 0.05])
    with pytest.raises(ValueError, match="exclude"):
        FeatureSpec(exclude=("no_such_feature",))
    with pytest.raises(ValueError, match="innovation needs a physics"):
        FeatureSpec(innovation=True)


def test_hybrid_without_correction_is_its_physics_estimator(tmp_path):
    """A hybrid whose network outputs exactly 0 returns its physics estimator's vy."""
    import estimators

    path = _random_checkpoint(tmp_path / "m", "ffn", "kinematic")
    from safetensors.numpy import load_file

    w = load_file(str(path))
    meta = json.loads((tmp_path / "m.json").read_text())
    w["out.weight"][0] = 0.0
    w["out.bias"][:] = 0.0
    spec = FeatureSpec.from_json(meta["features"])
    arch = ArchSpec.from_json(meta["arch"])
    from estimators.lstm.windows import Normalization

    norm = Normalization.from_json(meta["normalization"], spec.names)
    ckpt_mod.save(tmp_path / "z", arch, spec, norm, 0.2, w, {})
    s = _stream()
    got = WindowNetEstimator(tmp_path / "z").run(s)["vy"]
    want = estimators.make("kinematic").run(s)["vy"]
    np.testing.assert_allclose(got, want, atol=1e-15)


# --- leave one vehicle out ----------------------------------------------------------------------
def test_leave_one_vehicle_out_scores_unseen_runs():
    """Each vehicle's test runs are scored by a same-vehicle model that never saw them and by a
    model trained on the other vehicles only."""
    from estimators.learned.lovo import leave_one_vehicle_out, vehicle_test_runs

    config = _tiny_config(max_epochs=5, test_fraction=0.2, val_fraction=0.2)
    fleet = {"a": _dataset(10, seed=1, n=200), "b": _dataset(10, seed=2, n=200)}
    table, details = leave_one_vehicle_out(fleet, config)
    assert list(table["vehicle"]) == ["a", "b"]
    assert list(table["trained_on"]) == ["b", "a"]
    for name, row in table.set_index("vehicle").iterrows():
        test_runs = set(details[name]["test_runs"])
        assert test_runs == set(vehicle_test_runs(
            fleet[name].assign(run_id=fleet[name]["run_id"] + (0 if name == "a" else 10 ** 6)),
            config))
        # the same-vehicle model saw the vehicle's other runs only, the cross one the other
        # vehicle's runs only
        assert details[name]["same"]["dataset"]["n_runs"] == 10 - len(test_runs)
        assert details[name]["cross"]["dataset"]["n_runs"] == 10
        assert not test_runs & set(details[name]["same"]["split"]["test_runs"])
        assert np.isfinite(row["rmse_same_m_s"]) and row["rmse_same_m_s"] > 0
        assert row["ratio"] == pytest.approx(row["rmse_cross_m_s"] / row["rmse_same_m_s"])
    with pytest.raises(ValueError, match="at least 2 vehicles"):
        leave_one_vehicle_out({"a": fleet["a"]}, config)


# --- shipped checkpoints ------------------------------------------------------------------------
@pytest.mark.parametrize("name", [n for n in ckpt_mod.SHIPPED if ckpt_mod.paths(n)[0].is_file()])
def test_shipped_checkpoint_provenance(name):
    """Shipped checkpoints load verified and carry the protocol's provenance: run split, early
    stopping within the budget, the command, the dataset identity, held-out metrics."""
    meta = ckpt_mod.load(name).metadata
    n = meta.get("members", 1)
    assert meta["split"]["kind"] == "run" and meta["split"]["test_runs"]
    stopped = meta["epochs"]["stopped_by"]
    assert set(stopped if n > 1 else [stopped]) <= {"patience", "budget", "max_epochs"}
    # the budget holds per member and is checked between epochs
    assert meta["training_seconds"] <= n * (meta["epochs"]["budget_s"] + max(
        h["seconds"] for h in meta["history"]))
    assert meta["command"].startswith(("python -m estimators.learned.train",
                                       "study train --learned "))
    assert len(meta["dataset"]["hash"]) == 64
    assert ckpt_mod.paths(name)[0].stat().st_size < 1_000_000
    assert 0 < meta["test"]["rmse_m_s"] < meta["test"]["physics_rmse_m_s"] or \
        meta["features"]["physics"] is None


def test_ensemble_is_the_mixture_of_its_members(tmp_path):
    """An ensemble's vy is its members' mean; its vy_var is the mixture variance: the mean of
    the members' variances plus the spread of their means (so never below the former)."""
    for k in range(3):
        _random_checkpoint(tmp_path / f"m{k}", "ffn", "kinematic", seed=k)
    cks = [ckpt_mod.load(tmp_path / f"m{k}") for k in range(3)]
    c0 = cks[0]
    ckpt_mod.save(tmp_path / "ens", c0.arch, c0.features, c0.normalization,
                  c0.target_scale_m_s, [c.weights[0] for c in cks], {})
    assert ckpt_mod.load(tmp_path / "ens").metadata["members"] == 3
    s = _stream()
    outs = [WindowNetEstimator(tmp_path / f"m{k}").run(s) for k in range(3)]
    ens = WindowNetEstimator(tmp_path / "ens").run(s)
    vys = np.array([o["vy"] for o in outs])
    np.testing.assert_allclose(ens["vy"], vys.mean(axis=0), atol=1e-13)
    mean_var = np.mean([o["vy_var"] for o in outs], axis=0)
    np.testing.assert_allclose(ens["vy_var"], mean_var + vys.var(axis=0), rtol=1e-10)
    assert WindowNetEstimator(tmp_path / "ens").parameter_count() == 3 * \
        WindowNetEstimator(tmp_path / "m0").parameter_count()


def test_registered_hybrid_runs_with_variance():
    import estimators

    est = estimators.make("hybrid")
    assert est.tags.gives_covariance and est.outputs == ("vy", "vy_var")
    out = est.run(_stream(n=200))
    assert np.all(np.isfinite(out["vy"])) and np.all(out["vy_var"] > 0)
