"""Cache safety: damaged entries are misses, keys follow the files estimators read (issue 12/13)."""

from __future__ import annotations

import json
import shutil
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from estimators.base import Estimator
from estimators.params import load_single_track, vehicle_file
from estimators.validation import FileParameter
from study.config import load_study
from study.identity import estimator_identity
from study.runner import run_study
from study.tasks import EstimatorEntry, select_estimators
from tests.study.conftest import TINY_CELLS
from vehicle.sensor_spec import SensorSpec, load_sensor_spec

ACCURACY = ["rmse_vy", "mae_vy", "max_abs_error_vy", "rmse_sideslip_deg", "nrmse_vy"]


def _accuracy(result):
    m = result.metrics[result.metrics["metric"].isin(ACCURACY)]
    return m.sort_values(["estimator", "cell", "metric"])["value"].to_numpy()


@pytest.fixture()
def warm_cache(tiny_run, tmp_path):
    """A copy of the tiny study's whole cache (dataset and every estimate)."""
    _, _, cache = tiny_run
    dst = tmp_path / "cache"
    shutil.copytree(cache, dst)
    return dst


def test_truncated_estimate_is_recomputed_and_reported(tiny_run, tiny_study, warm_cache,
                                                       tmp_path):
    full, _, _ = tiny_run
    victim = sorted((warm_cache / "estimates").glob("*.parquet"))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    res = run_study(tiny_study, tmp_path / "out", cache_dir=warm_cache, workers=1)
    assert res.stats["estimated"] == 1 and res.stats["cached"] == 3
    assert len(res.stats["cache_invalid"]) == 1
    assert str(victim) in res.stats["cache_invalid"][0]
    assert "truncated or altered" in res.stats["cache_invalid"][0]
    assert np.allclose(_accuracy(res), _accuracy(full))
    # The entry is whole again: the next run uses it.
    again = run_study(tiny_study, tmp_path / "out", cache_dir=warm_cache, workers=1)
    assert again.stats["estimated"] == 0 and again.stats["cache_invalid"] == []


def test_a_valid_parquet_with_altered_values_is_not_used(tiny_run, tiny_study, warm_cache,
                                                         tmp_path):
    full, _, _ = tiny_run
    for victim in (warm_cache / "estimates").glob("*.parquet"):
        table = pq.read_table(victim)
        vy = pa.array(np.asarray(table.column("vy")) + 5.0)
        pq.write_table(table.set_column(table.schema.get_field_index("vy"), "vy", vy), victim)
    res = run_study(tiny_study, tmp_path / "out", cache_dir=warm_cache, workers=1)
    assert res.stats["estimated"] == 4 and len(res.stats["cache_invalid"]) == 4
    assert np.allclose(_accuracy(res), _accuracy(full))  # not RMSE + 5 m/s


def test_damaged_dataset_is_resimulated(tiny_run, tiny_study, warm_cache, tmp_path):
    full, _, _ = tiny_run
    folder = next(p for p in (warm_cache / "datasets").iterdir() if p.is_dir())
    samples = folder / "samples.parquet"
    samples.write_bytes(samples.read_bytes()[:-50])
    res = run_study(tiny_study, tmp_path / "out", cache_dir=warm_cache, workers=1)
    assert res.stats["simulated"]
    assert any("samples.parquet" in w for w in res.stats["cache_invalid"])
    assert np.allclose(_accuracy(res), _accuracy(full))


def test_the_report_lists_discarded_entries(tiny_run, tiny_study, warm_cache, tmp_path):
    from study.report import write_report

    victim = sorted((warm_cache / "estimates").glob("*.parquet"))[0]
    victim.write_bytes(b"garbage")
    res = run_study(tiny_study, tmp_path / "out", cache_dir=warm_cache, workers=1)
    text = write_report(res, tmp_path / "out", workers=1).read_text()
    assert "1 damaged cache entry found, discarded and recomputed" in text


# --- keys follow the contents of the files an estimator reads ------------------------------
def _identity(name: str, **params) -> str:
    from estimators.registry import get_class
    from study.cache import digest

    entry = EstimatorEntry(name, get_class(name), params)
    return digest(estimator_identity(entry, entry.build()))


def test_identity_follows_vehicle_and_noise_files(tmp_path):
    root = Path(__file__).resolve().parents[2]
    src = root / "estimators/data/vehicles/sedan_d.toml"
    veh = tmp_path / "car.toml"
    veh.write_text(src.read_text())
    noise_src = root / "estimators/data/tuning/default.toml"
    noise = tmp_path / "noise.toml"
    noise.write_text(noise_src.read_text())
    before = _identity("ekf", vehicle=str(veh), noise=str(noise))
    assert _identity("ekf", vehicle=str(veh), noise=str(noise)) == before
    veh.write_text(src.read_text().replace("mass_kg = 1530.0", "mass_kg = 1600.0"))
    assert veh.read_text() != src.read_text()
    after_vehicle = _identity("ekf", vehicle=str(veh), noise=str(noise))
    assert after_vehicle != before
    text = noise_src.read_text()
    # A comment changes the bytes, not the parsed file: the estimates stay valid.
    noise.write_text(text + "\n# reviewed\n")
    assert _identity("ekf", vehicle=str(veh), noise=str(noise)) == after_vehicle
    edited = text.replace("ay_std_m_s2 = 0.28", "ay_std_m_s2 = 3.0", 1)
    assert edited != text
    noise.write_text(edited)
    assert _identity("ekf", vehicle=str(veh), noise=str(noise)) != after_vehicle


class _Sensed(Estimator):
    """A plug-in that declares a sensor-spec file (its parameter is not named sensor_spec)."""

    required_channels = ("yaw_rate",)
    _parameter_constraints = {"sensors_file": FileParameter("sensor_spec", load=load_sensor_spec,
                                                            loaded=SensorSpec)}

    def __init__(self, sensors_file="default") -> None:
        self.sensors_file = sensors_file

    def _step(self, t, dt, z):
        return (0.0,)


def test_identity_follows_a_declared_sensor_spec_file(tmp_path):
    src = Path(__file__).resolve().parents[2] / "vehicle/data/sensors/default.toml"
    sens = tmp_path / "sensors.toml"
    sens.write_text(src.read_text())
    entry = EstimatorEntry("sensed", _Sensed, {"sensors_file": str(sens)})
    before = estimator_identity(entry, entry.build())
    text = src.read_text()
    sens.write_text(text.replace("noise_std = 0.0008726646259971648", "noise_std = 0.002", 1))
    assert estimator_identity(entry, entry.build()) != before
    # The study fills its sensor file into the declared parameter, whatever its name.
    (filled,), _ = select_estimators([EstimatorEntry("sensed", _Sensed)],
                                     study_defaults={"sensor_spec": str(sens)})
    assert filled.params == {"sensors_file": str(sens)}


def test_identity_follows_the_checkpoint_json_and_weights(tmp_path):
    pytest.importorskip("safetensors")
    from estimators.lstm.checkpoint import checkpoint_paths

    weights, meta = checkpoint_paths("lstm5")
    stem = tmp_path / "mine"
    shutil.copy(weights, stem.with_name("mine.safetensors"))
    shutil.copy(meta, stem.with_name("mine.json"))
    before = _identity("lstm5", checkpoint=str(stem))
    data = json.loads(stem.with_name("mine.json").read_text())
    data["edited"] = True  # any change of the JSON's bytes
    stem.with_name("mine.json").write_text(json.dumps(data))
    after_json = _identity("lstm5", checkpoint=str(stem))
    assert after_json != before
    w = stem.with_name("mine.safetensors")
    raw = bytearray(w.read_bytes())
    raw[-1] ^= 1
    w.write_bytes(bytes(raw))
    assert _identity("lstm5", checkpoint=str(stem)) != after_json


ESTIMATOR_VEHICLE_STUDY = """
name = "tiny_ev"
estimators = ["kinematic", "ekf"]
estimator_vehicle = "car.toml"
""" + TINY_CELLS


def _cli_run(*args: str) -> str:
    """``study run`` in a fresh interpreter, as a user reruns it (no in-process caches)."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", "from study.cli import app; app()", "run",
                          *args], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return res.stderr


@pytest.mark.slow
def test_editing_the_estimators_vehicle_file_redoes_exactly_its_estimates(primed_cache,
                                                                          tmp_path):
    import pandas as pd

    # The estimators' own vehicle file (single-track), copied to be edited.
    src = Path(__file__).resolve().parents[2] / "estimators/data/vehicles/sedan_d.toml"
    car = tmp_path / "car.toml"
    car.write_text(src.read_text())
    path = tmp_path / "tiny_ev.toml"
    path.write_text(textwrap.dedent(ESTIMATOR_VEHICLE_STUDY))
    study = load_study(path)
    assert study.estimator_vehicle == str(car.resolve()) and study.vehicle == "sedan_d"
    out = tmp_path / "out"
    args = ("--config", str(path), "--out", str(out), "--cache", str(primed_cache),
            "--workers", "1")
    assert "(4 run, 0 cached, simulation cached)" in _cli_run(*args)
    m1 = pd.read_csv(out / "metrics.csv").set_index(["estimator", "cell", "metric"])["value"]
    car.write_text(src.read_text().replace("mass_kg = 1530.0", "mass_kg = 1700.0"))
    # Only the EKF reads the file: its two cells are redone, the kinematic ones are cached.
    assert "(2 run, 2 cached, simulation cached)" in _cli_run(*args)
    m2 = pd.read_csv(out / "metrics.csv").set_index(["estimator", "cell", "metric"])["value"]
    assert m1[("kinematic", "v40_mu1", "rmse_vy")] == m2[("kinematic", "v40_mu1", "rmse_vy")]
    # Both EKF runs give estimates (not two failures, whose NaNs would also "differ").
    assert np.isfinite([m1[("ekf", "v40_mu1", "rmse_vy")], m2[("ekf", "v40_mu1", "rmse_vy")]]).all()
    assert m1[("ekf", "v40_mu1", "rmse_vy")] != m2[("ekf", "v40_mu1", "rmse_vy")]


def test_identity_follows_a_single_track_vehicle_file(tmp_path):
    # The estimators' own vehicle files (estimators/params.py) are hashed by content too.
    pytest.importorskip("estimators.params")
    src = Path(__file__).resolve().parents[2] / "estimators/data/vehicles/sedan_d.toml"
    st = tmp_path / "car.toml"
    st.write_text(src.read_text())
    before = _identity("ekf", vehicle=str(st))
    st.write_text(src.read_text() + "\n# a comment only\n")
    assert _identity("ekf", vehicle=str(st)) == before
    st.write_text(src.read_text().replace("mass_kg = 1530.0", "mass_kg = 1600.0"))
    assert _identity("ekf", vehicle=str(st)) != before


class CarReader(Estimator):
    """A plug-in whose single-track vehicle parameter is called ``car`` (declared a vehicle
    file): ``vy`` is ``1e-4 mass_kg x yaw_rate``, so an edited mass shows in the estimate."""

    required_channels = ("yaw_rate",)
    _parameter_constraints = {"car": vehicle_file()}

    def __init__(self, car="sedan_d_oracle") -> None:
        self.car = car

    def _reset(self) -> None:
        self.mass_ = load_single_track(self.car).mass_kg

    def _step(self, t, dt, z):
        return (1e-4 * self.mass_ * (z[0] if z[0] == z[0] else 0.0),)


PLUGIN_STUDY = """
name = "tiny_car"
estimators = ["kinematic"]
estimator_vehicle = "car.toml"
""" + TINY_CELLS


def test_a_plugin_vehicle_parameter_named_car_gets_the_study_vehicle_and_fresh_estimates(
        primed_cache, tmp_path):
    # issue 20: the study hands estimator_vehicle to the parameter declared a vehicle file,
    # whatever its name, and the cache key follows that file's contents.
    src = Path(__file__).resolve().parents[2] / "estimators/data/vehicles/sedan_d.toml"
    car = tmp_path / "car.toml"
    car.write_text(src.read_text())
    path = tmp_path / "tiny_car.toml"
    path.write_text(textwrap.dedent(PLUGIN_STUDY))
    study = load_study(path)
    plugin = [EstimatorEntry("car_reader", CarReader)]
    first = run_study(study, tmp_path / "out", estimators=plugin, cache_dir=primed_cache,
                      workers=1)
    (entry,) = first.estimators
    assert entry.params == {"car": str(car.resolve())}
    assert first.stats["estimated"] == 2 and first.stats["cached"] == 0
    again = run_study(study, tmp_path / "out", estimators=plugin, cache_dir=primed_cache,
                      workers=1)
    assert again.stats["estimated"] == 0 and again.stats["cached"] == 2
    car.write_text(src.read_text().replace("mass_kg = 1530.0", "mass_kg = 1700.0"))
    edited = run_study(study, tmp_path / "out", estimators=plugin, cache_dir=primed_cache,
                       workers=1)
    assert edited.stats["estimated"] == 2 and edited.stats["cached"] == 0
    vy = [r.estimates.loc[r.estimates["estimator"] == "car_reader", "vy"].abs().max()
          for r in (first, edited)]
    assert vy[1] == pytest.approx(vy[0] * 1700.0 / 1530.0)
