"""The whole log path on the third-party CarMaker log: import, every estimator, errors, report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from estimators.base import Estimator
from study.logs import LogError, import_logs, load_map
from study.logs.run import run_logs
from tests.estimators.checks import CARMAKER_RATIO, assert_log_rmse, check_carmaker_log
from vehicle.config import ConfigError

ROOT = Path(__file__).resolve().parents[2]
LOG = ROOT / "tests/data/carmaker/lc_turning.csv"
MAP = ROOT / "examples/carmaker/map.toml"
VEHICLE = ROOT / "examples/carmaker/vehicle.toml"
ESTIMATOR_VEHICLE = ROOT / "examples/carmaker/estimator_vehicle.toml"
MODEL_BASED = ("ekf", "ukf", "luenberger", "sliding_mode")
ALL = ("kinematic", *MODEL_BASED)


class WheelSpeedEstimator(Estimator):
    """A stand-in for any estimator that needs wheel speeds (the log has none)."""

    required_channels = ("wheel_speed_fl", "wheel_speed_rr", "vx")

    def _step(self, t, dt, z):
        return (0.0,)


def test_shipped_files_are_there_with_their_licence():
    folder = LOG.parent
    assert (folder / "LICENSE").read_text().startswith("MIT License")
    assert "nastarankhds/Extended-Kalman-Filter" in (folder / "README.md").read_text()
    assert len(pd.read_csv(LOG)) == 3051


def test_vehicle_file_matches_the_logs_parameters():
    from estimators.model import model_params
    from vehicle.params import load_vehicle

    vp = load_vehicle(VEHICLE)
    assert (vp.mass_kg, vp.yaw_inertia_kgm2, vp.cog_to_front_axle_m, vp.cog_to_rear_axle_m,
            vp.track_front_m, vp.track_rear_m, vp.cog_height_m) == (
        1574.0, 2243.043, 1.024, 1.602, 1.55, 1.521, 0.561)
    # The estimators' own file gives the same car (given figures) and axle stiffnesses; the
    # plant file's tyre at static load reproduces them (study.oracle).
    from study.oracle import oracle_single_track

    mp = model_params(ESTIMATOR_VEHICLE)
    assert mp.front.cornering_stiffness_n_rad == pytest.approx(1.8897e5, rel=1e-5)
    assert mp.rear.cornering_stiffness_n_rad == pytest.approx(1.4990e5, rel=1e-5)
    derived = oracle_single_track(VEHICLE)
    assert derived.cornering_stiffness_front_n_rad == pytest.approx(1.8897e5, rel=1e-4)
    assert derived.cornering_stiffness_rear_n_rad == pytest.approx(1.4990e5, rel=1e-4)
    assert (derived.mass_kg, derived.yaw_inertia_kgm2) == (1574.0, 2243.043)


def test_import_of_the_carmaker_log():
    res = import_logs([LOG], MAP, VEHICLE)
    raw = pd.read_csv(LOG)
    assert res.channels == ("steering_wheel_angle", "ax", "ay", "yaw_rate", "vx")
    assert res.has_truth and res.warnings == ()
    runs = res.dataset.runs
    assert list(runs["cell"]) == ["lc_turning/lane change", "lc_turning/turn"]
    s = res.dataset.stream(1)
    assert s["t"].iloc[-1] == pytest.approx(30.49)  # the padding row at 30.5 s is left out
    # 0.01 s samples on a 5 ms grid: every other grid point is a log row (1.011 s, 1.021 s...
    # are not; the grid's 12.5 s lies between 12.491 and 12.501 s).
    row = raw[np.isclose(raw["Time"], 20.001)].iloc[0]
    k = int(np.argmin(np.abs(s["t"] - 20.0)))
    front = 0.5 * (row["Car.SteerAngleFL"] + row["Car.SteerAngleFR"])
    assert s["steering_wheel_angle"].iloc[k] == pytest.approx(16.0 * front, abs=2e-3)
    assert np.isfinite(s[["true_vy", "ay", "yaw_rate", "vx"]].to_numpy()).all()
    assert np.abs(s["true_vy"]).max() == pytest.approx(0.624, abs=1e-3)


def _check_run(res, out):
    assert set(res.estimators) == set(ALL)
    rmse = res.table("rmse_vy")
    # One row per log segment, in log order; the estimators are the columns.
    assert list(rmse.index) == ["lc_turning/lane change", "lc_turning/turn"]
    assert list(rmse.columns) == list(ALL)
    assert np.isfinite(rmse.to_numpy()).all() and (rmse.to_numpy() > 0).all()
    # Every estimator follows the truth (peak |vy| 0.62 m/s) within a few cm/s.
    assert (rmse.to_numpy() < 0.05).all()
    # Issue 23: kinematic integration passes that, and so would a wrong estimator on the lane
    # change (true vy RMS 0.031 m/s): each segment's RMSE within a fraction of its true vy's
    # RMS (checks.CARMAKER_RATIO, with the values measured; vy = 0 gives 1.0).
    for name in ALL:
        assert_log_rmse(rmse[name].to_dict(), CARMAKER_RATIO, f"study runner, {name}")
    assert np.isfinite(res.table("mae_vy").to_numpy()).all()
    metrics = pd.read_csv(out / "metrics.csv")
    assert np.isfinite(metrics[metrics["metric"] == "rmse_vy"]["value"]).all()
    est = pd.read_parquet(out / "estimates.parquet")
    assert set(est["estimator"]) == set(ALL) and np.isfinite(est["vy"]).all()
    text = (out / "report.md").read_text()
    assert "## Logs" in text and "lc_turning/turn" in text
    assert "Truth: lateral velocity from the logs" in text
    return rmse


@pytest.mark.parametrize("name", ALL)
def test_every_estimator_follows_the_logs_truth(name):
    """The check the meta-test runs on wrong estimators (test_wrong_estimators_fail.py), on the
    estimators as the log runner builds them (the estimators' vehicle file)."""
    import functools

    import estimators

    kw = {} if name == "kinematic" else {"vehicle": str(ESTIMATOR_VEHICLE)}
    check_carmaker_log(functools.partial(estimators.make, name, **kw))


def test_whole_path_with_the_study_runner(tmp_path):
    res = run_logs([LOG], MAP, tmp_path, vehicle=VEHICLE, estimator_vehicle=ESTIMATOR_VEHICLE,
                   estimators=list(ALL), workers=1)
    _check_run(res, tmp_path)
    assert not any("derived from" in w.problem for w in res.warnings)
    # Log reports are ordinary files, as a study's.
    assert (tmp_path / "report.md").stat().st_mode & 0o777 == 0o666 & ~_umask()


def _umask() -> int:
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_default_selection_skips_what_the_log_cannot_feed(tmp_path):
    from study.tasks import EstimatorEntry

    wheels = EstimatorEntry("wheels", WheelSpeedEstimator)
    with pytest.raises(ConfigError, match="'wheels' needs channel.s. wheel_speed_fl, "
                       "wheel_speed_rr, which the streams lack"):
        run_logs([LOG], MAP, tmp_path / "o", vehicle=VEHICLE, estimators=["kinematic", wheels])
    assert not (tmp_path / "o").exists()
    res = run_logs([LOG], MAP, tmp_path / "all", vehicle=VEHICLE, workers=1)
    # Without an estimators' file: derived from the plant file, and the report says so.
    assert any("single-track parameters derived from" in w.problem for w in res.warnings)
    assert np.isfinite(res.table("rmse_vy").to_numpy()).all()
    # The 12-channel LSTM needs what the CarMaker log lacks; it is named, not run.
    assert "lstm" not in res.estimators and "throttle" in res.skipped["lstm"]
    assert set(ALL) <= set(res.estimators)
    text = (tmp_path / "all/report.md").read_text()
    assert f"**lstm**: {res.skipped['lstm']}" in text


def test_no_truth_gives_estimates_without_errors(tmp_path):
    cmap = load_map(MAP)
    bare = tmp_path / "map.toml"
    text = MAP.read_text()
    bare.write_text(text[:text.index("[truth.true_vy]")] + text[text.index("[run]"):])
    assert not load_map(bare).truth and cmap.truth
    res = run_logs([LOG], bare, tmp_path / "out", vehicle=VEHICLE, estimators=["kinematic"],
                   workers=1)
    assert np.isnan(res.table("rmse_vy").to_numpy()).all()
    assert any("no error metrics" in w.problem for w in res.warnings)
    report = (tmp_path / "out/report.md").read_text()
    assert "**Truth: none.**" in report
    assert np.isfinite(pd.read_parquet(tmp_path / "out/estimates.parquet")["vy"]).all()


def test_nothing_is_written_on_bad_input(tmp_path):
    out = tmp_path / "out"
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(LogError, match="empty.csv: empty file"):
        run_logs([LOG, empty], MAP, out, vehicle=VEHICLE)
    with pytest.raises(ConfigError, match="unknown estimator 'nope'"):
        run_logs([LOG], MAP, out, vehicle=VEHICLE, estimators=["nope"])
    assert not out.exists()


def test_cli_run_log(tmp_path):
    from typer.testing import CliRunner

    from study.cli import app

    runner = CliRunner()
    out = tmp_path / "out"
    res = runner.invoke(app, ["run-log", "--log", str(LOG), "--map", str(MAP), "--out", str(out),
                              "--estimators", "kinematic,luenberger", "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert (out / "report.md").is_file() and (out / "metrics.csv").is_file()
    # No --vehicle: sedan_d, and the report says so.
    assert "no vehicle given" in (out / "report.md").read_text()
    bad = runner.invoke(app, ["run-log", "--log", str(tmp_path / "nope.csv"), "--map", str(MAP),
                              "--out", str(tmp_path / "o2")])
    assert bad.exit_code == 2 and "nope.csv: file not found" in bad.output
    assert not (tmp_path / "o2").exists()


def test_cli_run_with_log_options(tmp_path):
    from typer.testing import CliRunner

    from study.cli import app

    runner = CliRunner()
    # The README's command: a checkout without it fails here (it turned into a skip before).
    assert "--log" in runner.invoke(app, ["run", "--help"]).output
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", "--log", str(LOG), "--map", str(MAP), "--vehicle",
                              str(VEHICLE), "--estimators", "kinematic", "--out", str(out),
                              "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "lc_turning/turn" in (out / "report.md").read_text()
    assert runner.invoke(app, ["run", "--log", str(LOG)]).exit_code == 2  # no --map


def test_workers_reach_every_pool(tmp_path, monkeypatch):
    # --workers 1 means one process for the estimates and for the figures alike.
    import study.execute

    seen = []
    real = study.execute.run_tasks

    def spy(fn, tasks, on_done, *, workers=None, scheduler=None):
        seen.append((getattr(fn, "__name__", "?"), workers))
        return real(fn, tasks, on_done, workers=workers, scheduler=scheduler)

    monkeypatch.setattr(study.execute, "run_tasks", spy)
    run_logs([LOG], MAP, tmp_path, vehicle=VEHICLE, estimator_vehicle=ESTIMATOR_VEHICLE,
             estimators=["kinematic"], workers=1)
    assert ("draw", 1) in seen and ("estimate_task", 1) in seen
    assert all(w == 1 for _, w in seen)
