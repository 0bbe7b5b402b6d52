"""`study train --learned`, the training-data campaigns, held readings and the selection score
(issue 11: protocol, provenance, clean selection)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from estimators.learned.train import held_readings

torch = pytest.importorskip("torch")

pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("torch_one_thread")]


# --- held readings ------------------------------------------------------------------------------
def test_held_readings_hold_within_a_run_only():
    """A NaN/inf reading holds the run's last valid one; a run's leading NaN takes its own first
    valid reading, never the previous run's."""
    s = pd.DataFrame({"run_id": [0, 0, 0, 1, 1, 1],
                      "ay": [1.0, np.nan, np.inf, np.nan, 5.0, 6.0],
                      "vx": [10.0, 11.0, 12.0, 20.0, np.nan, 22.0]})
    z = held_readings(s, ("ay", "vx"))
    np.testing.assert_array_equal(z[:, 0], [1.0, 1.0, 1.0, 5.0, 5.0, 6.0])
    np.testing.assert_array_equal(z[:, 1], [10.0, 11.0, 12.0, 20.0, 20.0, 22.0])


def test_held_readings_refuse_a_channel_without_any_reading():
    s = pd.DataFrame({"run_id": [0, 0, 1], "ay": [1.0, 2.0, np.nan], "vx": [1.0, 1.0, 1.0]})
    with pytest.raises(ValueError, match=r"\['ay'\].*run 1"):
        held_readings(s, ("ay", "vx"))


# --- datasets -----------------------------------------------------------------------------------
def _synthetic_dataset(folder, n_runs: int, seed: int):
    """A saved dataset whose true vy is 0.05 ay (+ noise): learnable from the ay window."""
    from estimators.testing import synthetic_stream
    from vehicle.dataset import save_dataset
    from vehicle.simulate import Dataset

    frames = []
    rng = np.random.default_rng(seed)
    for k in range(n_runs):
        s = synthetic_stream(duration_s=1.5, seed=seed * 100 + k)
        s["true_vy"] = 0.05 * s["ay"] + 0.005 * rng.normal(size=len(s))
        s["true_vx"] = s["vx"]
        s["run_id"] = k
        frames.append(s)
    samples = pd.concat(frames, ignore_index=True)
    runs = pd.DataFrame({"run_id": range(n_runs), "manoeuvre": "slalom", "speed_kmh": 60.0,
                         "mu": 1.0, "seed": 0})
    return save_dataset(Dataset(runs=runs, samples=samples, attrs={"vehicle": "sedan_d"}),
                        folder)


def test_combined_samples_keep_runs_apart(tmp_path):
    from study.training import combined_samples

    a = _synthetic_dataset(tmp_path / "a", 3, seed=1)
    b = _synthetic_dataset(tmp_path / "b", 2, seed=2)
    one, h_a, _ = combined_samples([a])
    assert h_a == json.loads((a / "dataset.json").read_text())["hash"]
    both, h_ab, sources = combined_samples([a, b])
    assert both["run_id"].nunique() == 5 and len(both) == len(one) + sum(
        s["n_samples"] for s in sources[1:])
    assert len(h_ab) == 64 and h_ab not in (h_a, sources[1]["hash"])
    # the runs of b come after a's, in their order
    assert list(both["run_id"].drop_duplicates()) == [0, 1, 2, 3, 4]


def test_cli_train_learned_writes_provenance_and_resumes(tmp_path):
    """`study train --learned` writes a checkpoint the estimator loads, with the command that
    reproduces it, package version, commit, dataset hash and fingerprint; rerunning the command
    resumes the finished state (same weights, no new epochs)."""
    from typer.testing import CliRunner

    from estimators.learned.checkpoint import load
    from estimators.learned.estimator import WindowNetEstimator
    from estimators.testing import synthetic_stream
    from study.cli import app

    a = _synthetic_dataset(tmp_path / "a", 6, seed=1)
    b = _synthetic_dataset(tmp_path / "b", 6, seed=2)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('kind = "ffn"\nhidden = 8\nlayers = 1\ntaps = [10, 5, 0]\nstride = 4\n'
                   'patience = 3\nmax_epochs = 3\nbudget_s = 30.0\ntest_fraction = 0.2\n'
                   'val_fraction = 0.2\n')
    out = tmp_path / "m"
    args = ["train", "--learned", str(cfg), "--data", str(a), "--data", str(b), "--out",
            str(out), "--seed", "2", "-q"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    meta = load(out).metadata
    assert meta["command"].startswith("study train --learned ")
    assert f"--data {a} --data {b}" in meta["command"] and "--seed 2" in meta["command"]
    assert meta["split"]["kind"] == "run" and meta["epochs"]["run"] <= 3
    assert meta["package_version"] and meta["commit"]
    assert [s["path"] for s in meta["data_sources"]] == [str(a), str(b)]
    assert meta["training_data_fingerprint"]["n_runs"] == 12
    w1 = load(out).weights
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    again = load(out)
    assert again.metadata["epochs"] == meta["epochs"]
    for k in w1[0]:
        np.testing.assert_array_equal(again.weights[0][k], w1[0][k])
    out_vy = WindowNetEstimator(out).run(synthetic_stream(duration_s=0.5))["vy"]
    assert out_vy.notna().all()


def test_cli_train_learned_names_an_unknown_configuration(tmp_path):
    from typer.testing import CliRunner

    from study.cli import app

    a = _synthetic_dataset(tmp_path / "a", 4, seed=1)
    res = CliRunner().invoke(app, ["train", "--learned", "no_such_config", "--data", str(a),
                                   "--out", str(tmp_path / "m"), "-q"])
    assert res.exit_code != 0
    assert "no_such_config" in res.output and "shipped" in res.output


def test_cli_train_lstm_takes_one_dataset(tmp_path):
    from typer.testing import CliRunner

    from study.cli import app

    a = _synthetic_dataset(tmp_path / "a", 2, seed=1)
    res = CliRunner().invoke(app, ["train", "--data", str(a), "--data", str(a), "--out",
                                   str(tmp_path / "m"), "-q"])
    assert res.exit_code != 0 and "one dataset folder, got 2" in res.output


# --- selection ----------------------------------------------------------------------------------
def test_validation_scores_are_per_run_rmse(tmp_path):
    """The selection score is the mean over runs of each run's vy RMSE against the truth (on
    the samples at >= 5 km/h after the warm-up), recomputed here by hand for the open-loop
    integrator."""
    from estimators.registry import make
    from study.training import validation_scores

    a = _synthetic_dataset(tmp_path / "a", 3, seed=4)
    per_run, summary = validation_scores({"kin": "kinematic"}, [a], warmup_s=0.5)
    samples = pd.read_parquet(a / "samples.parquet")
    est = make("kinematic")
    expected = []
    for _, g in samples.groupby("run_id"):
        vy = est.run(g.loc[:, ["t", *est.required_channels]])["vy"].to_numpy()
        t = g["t"].to_numpy()
        keep = (g["true_vx"].to_numpy() >= 5.0 / 3.6) & (t >= t[0] + 0.5)
        assert 0 < keep.sum() < len(keep)
        expected.append(np.sqrt(np.mean((vy[keep] - g["true_vy"].to_numpy()[keep]) ** 2)))
    np.testing.assert_allclose(per_run["rmse_m_s"], expected, rtol=1e-12)
    assert summary.loc["kin", "mean_rmse_m_s"] == pytest.approx(np.mean(expected), rel=1e-12)
    assert summary.loc["kin", "slalom"] == pytest.approx(np.mean(expected), rel=1e-12)


# --- data campaigns -----------------------------------------------------------------------------
def test_shipped_data_campaigns_hold_out_the_dlc():
    """No shipped training or selection campaign draws the DLC (the reference study's test);
    the selection sets are fault-free, nominal cars at 60-90 km/h."""
    from study.campaign_draw import load_campaign
    from study.training_data import DATASETS_DIR

    files = sorted(DATASETS_DIR.glob("*.toml"))
    assert {f.stem for f in files} >= {"fleet_train", "sedan_train", "sedan_val", "fleet_val"}
    for f in files:
        spec = load_campaign(f).spec
        assert "dlc" not in spec.manoeuvres, f
        if f.stem.endswith("_val"):
            assert spec.p_fault == 0 and spec.variants_per_vehicle == 1
            assert (spec.speed_kmh_min, spec.speed_kmh_max) == (60.0, 90.0)
    seeds = [load_campaign(f).spec.seed for f in files]
    assert len(set(seeds)) == len(seeds)  # every campaign draws its own records


def test_data_campaign_writes_one_dataset_per_vehicle(tmp_path):
    from study.training_data import simulate_data_campaign
    from vehicle.dataset import load_dataset

    camp = tmp_path / "c.toml"
    camp.write_text('name = "c"\n[campaign]\nn_records = 3\nseed = 5\n'
                    'vehicles = ["sedan_d", "city_car"]\nmanoeuvres = ["sine_dwell"]\n'
                    'speed_kmh_min = 60.0\nspeed_kmh_max = 70.0\np_fault = 0.0\n'
                    'variants_per_vehicle = 1\n')
    written = simulate_data_campaign(camp, tmp_path / "out")
    from study.campaign_draw import draw_records, load_campaign

    recs = draw_records(load_campaign(camp).spec)
    for vehicle, folder in written.items():
        ds = load_dataset(folder)
        mine = [r for r in recs if r.vehicle == vehicle]
        assert list(ds.runs["record"]) == [r.index for r in mine]
        assert ds.attrs["vehicle"] == vehicle and ds.attrs["data_campaign"] == "c"
        assert np.all(np.isfinite(ds.samples["true_vy"]))
    assert sorted(written) == sorted({r.vehicle for r in recs})


# --- report -------------------------------------------------------------------------------------
def test_lovo_table_flags_the_criterion(tmp_path):
    """The report's LOVO table shows each held-out car with its ratio and whether it is within
    issue 11's 1.5x; the counts in its sentence follow the rows."""
    from study.report import lovo_table

    csv = tmp_path / "lovo.csv"
    pd.DataFrame({"vehicle": ["a", "b", "c"], "n_test_runs": [5, 6, 7],
                  "rmse_same_m_s": [0.1, 0.2, 0.1], "rmse_cross_m_s": [0.12, 0.4, 0.15],
                  "ratio": [1.2, 2.0, 1.5], "trained_on": ["b,c", "a,c", "a,b"]}).to_csv(
        csv, index=False)
    text = lovo_table(csv)
    rows = [line for line in text.splitlines() if line.startswith("| a ") or
            line.startswith("| b ") or line.startswith("| c ")]
    assert [r.rstrip(" |").split("| ")[-1] for r in rows] == ["yes", "no", "yes"]
    assert "2 of 3 cars within 1.5x" in text and "median ratio 1.50" in text
    assert lovo_table(tmp_path / "missing.csv") is None
