"""LSTM training: the reference protocol on a tiny grid, resuming, fit, `study train`."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

torch = pytest.importorskip("torch")

from estimators.lstm.checkpoint import read_metadata, save_checkpoint  # noqa: E402
from estimators.lstm.config import TrainConfig  # noqa: E402
from estimators.lstm.estimator import LSTM5Estimator, LSTMEstimator  # noqa: E402
from estimators.lstm.network import LateralVelocityLSTM, parameter_count  # noqa: E402
from estimators.lstm.train import Hooks, TrainingError, train  # noqa: E402
from estimators.testing import synthetic_stream  # noqa: E402
from vehicle.channels import BASIC_NAMES, SENSOR_NAMES  # noqa: E402

pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("torch_one_thread")]


# --- fixtures ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_samples():
    """Eight 4 s J-turns of the small training grid (left turns), simulated once."""
    from vehicle.grids import grid
    from vehicle.simulate import simulate

    scenarios = [dataclasses.replace(s, duration_s=4.0) for s in grid("train-small")[::2]]
    return simulate(scenarios, workers=2).samples


TINY = dict(hidden_size=32, dense_size=16, max_epochs=4, retrain=False, seed=1)


@pytest.fixture(scope="module")
def tiny_trained(tiny_samples, tmp_path_factory):
    """A seq_len 3 network trained on the tiny grid, saved as a checkpoint."""
    cfg = TrainConfig(seq_len=3, **TINY)
    result = train(tiny_samples, cfg, dataset_hash="tiny", device="cpu")
    path = save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny", result.weights,
                           result.metadata)
    return result, path


# --- training ------------------------------------------------------------------------------------
def test_tiny_grid_trains_and_validation_loss_falls(tiny_trained):
    result, _ = tiny_trained
    hist = [r for r in result.metadata["history"] if r["phase"] == "search"]
    assert len(hist) == 4
    assert hist[-1]["val_loss"] < 0.5 * hist[0]["val_loss"]
    assert result.metadata["losses"]["validation"] == min(r["val_loss"] for r in hist)
    assert result.metadata["split"]["kind"] == "random"
    assert result.metadata["parameter_count_trainable"] == parameter_count(
        LateralVelocityLSTM(12, 32, 16))


def test_training_is_seeded_and_resumes_exactly(tiny_samples, tmp_path):
    cfg = TrainConfig(seq_len=2, hidden_size=16, dense_size=8, max_epochs=2, retrain=True,
                      split="run", seed=2)
    whole = train(tiny_samples, cfg, dataset_hash="h", device="cpu")
    # Interrupted after the first epoch (its state is saved), then resumed.
    work = tmp_path / "work"

    def interrupt(record):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(tiny_samples, cfg, dataset_hash="h", work_dir=work, device="cpu",
              hooks=Hooks(epoch_end=interrupt))
    assert json.loads((work / "state.json").read_text())["epoch"] == 1
    resumed = train(tiny_samples, cfg, dataset_hash="h", work_dir=work, device="cpu")
    assert resumed.metadata["epochs"]["search"] == 2
    for k, v in whole.weights.items():
        assert np.array_equal(v, resumed.weights[k]), k
    with pytest.raises(TrainingError, match="another training"):
        train(tiny_samples, dataclasses.replace(cfg, seed=3), dataset_hash="h", work_dir=work,
              device="cpu")
    with pytest.raises(TrainingError, match="another training"):
        train(tiny_samples, cfg, dataset_hash="other", work_dir=work, device="cpu")


def test_fit_trains_a_variant(tiny_samples):
    streams, truths = [], []
    for _, run in tiny_samples.groupby("run_id"):
        streams.append(run[["t", *SENSOR_NAMES]])
        truths.append(run[["t", "true_vy"]])
    est = LSTM5Estimator(checkpoint=None, seq_len=2, hidden_size=8, max_epochs=1)
    assert est.required_channels == BASIC_NAMES
    est.fit(streams, truths)
    assert est.model_.channels == BASIC_NAMES and est.model_.seq_len == 2
    assert est.get_params()["channels"] is None  # fit changed no parameter
    out = est.run(streams[0])
    assert np.all(np.isfinite(out["vy"]))


def test_cli_train_writes_a_loadable_checkpoint(tiny_samples, tmp_path):
    from typer.testing import CliRunner

    from study.cli import app
    from vehicle.dataset import save_dataset
    from vehicle.simulate import Dataset

    runs = pd.DataFrame({"run_id": sorted(tiny_samples["run_id"].unique())})
    runs = runs.assign(manoeuvre="jturn", speed_kmh=40.0, mu=1.0, seed=0)
    folder = save_dataset(Dataset(runs=runs, samples=tiny_samples, attrs={}), tmp_path / "ds")
    out = tmp_path / "m"
    args = ["train", "--data", str(folder), "--out", str(out), "--channels", "basic",
            "--seq-len", "2", "--hidden-size", "8", "--max-epochs", "1", "--split", "run", "-q"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    meta = read_metadata(out)
    assert meta["split"]["kind"] == "run" and meta["epochs"]["retrain"] == 1
    assert meta["dataset"]["hash"] == json.loads((folder / "dataset.json").read_text())["hash"]
    assert meta["command"].startswith("study train --data ")
    assert "--channels basic" in meta["command"] and "--split run" in meta["command"]
    assert LSTMEstimator(checkpoint=out).run(synthetic_stream(duration_s=0.2))["vy"].notna().all()


def test_device_auto_picks_cuda_only_when_present():
    from estimators.lstm.train import resolve_device

    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == expected
    assert resolve_device("cpu").type == "cpu"
