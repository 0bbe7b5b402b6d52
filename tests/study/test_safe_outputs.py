"""Nothing lost, nothing half-written, one-line errors (issue 21: data loss and tracebacks)."""

from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from estimators.identify import IdentificationError
from estimators.validation import UnknownParameterError
from study import execute
from study.cli import app
from study.config import load_study
from study.identify import main as identify_main
from study.logs.channel_map import load_map
from study.logs.errors import LogError
from study.logs.importer import import_logs
from study.outdir import MANIFEST, OutDirError, check_out_dir
from study.runner import run_on_dataset
from vehicle.config import ConfigError
from vehicle.dataset import Dataset, load_dataset, save_dataset
from vehicle.params import load_vehicle

runner = CliRunner()


def _one_line_error(res) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2, res.output
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    assert "Traceback" not in res.output
    return lines[0]


@pytest.fixture(scope="module")
def tiny_ds(tmp_path_factory, tiny_run):
    """The tiny study's dataset as a dataset folder."""
    result, out, cache = tiny_run
    folder = next(p for p in (cache / "datasets").iterdir() if p.is_dir())
    return load_dataset(folder)


# --- data loss -------------------------------------------------------------------------------
def test_simulate_keeps_a_users_files_in_a_dataset_folder(tmp_path, tiny_ds):
    ds = tmp_path / "DS"
    save_dataset(tiny_ds, ds)
    (ds / "notes.txt").write_text("mine")
    (ds / "sub").mkdir()
    (ds / "sub" / "data.csv").write_text("a\n1\n")
    res = runner.invoke(app, ["simulate", "--grid", "test-small", "--out", str(ds), "-q"])
    assert "notes.txt, sub" in _one_line_error(res)
    assert (ds / "notes.txt").read_text() == "mine"
    assert (ds / "sub" / "data.csv").read_text() == "a\n1\n"
    with pytest.raises(FileExistsError, match="notes.txt"):  # the writer refuses on its own
        save_dataset(tiny_ds, ds)
    assert (ds / "notes.txt").read_text() == "mine"


def test_a_dataset_folder_follows_the_umask(tmp_path, tiny_ds):
    old = os.umask(0o022)
    try:
        folder = save_dataset(tiny_ds, tmp_path / "DS")
    finally:
        os.umask(old)
    assert folder.stat().st_mode & 0o777 == 0o755


def test_a_dataset_written_through_a_symlink_keeps_the_link(tmp_path, tiny_ds):
    real = save_dataset(tiny_ds, tmp_path / "real")
    link = tmp_path / "link"
    link.symlink_to(real)
    assert save_dataset(tiny_ds, link) == real.resolve()
    assert link.is_symlink() and (real / "samples.parquet").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]  # no .old-<uuid>


def _bad_campaign(tmp_path: Path, key: str, value: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(textwrap.dedent(f"""
        name = "bad"
        estimators = ["kinematic"]
        [campaign]
        n_records = 2
        {key} = {value}
    """))
    return path


@pytest.mark.parametrize(("key", "value"), [("vehicles", '["nope"]'), ("sensors", '"nope"'),
                                            ("faults_from", '"nope"')])
def test_a_refused_campaign_leaves_the_old_manifest(tmp_path, key, value):
    from study.campaign import load_campaign, run_campaign

    old = tmp_path / "OLD"
    old.mkdir()
    manifest = json.dumps({"kind": "campaign", "campaign": "old", "n_records": 7})
    (old / MANIFEST).write_text(manifest)
    (old / "report.md").write_text("old report")
    path = _bad_campaign(tmp_path, key, value)
    if key == "faults_from":
        path.write_text(path.read_text() + "p_fault = 0.5\n")
    with pytest.raises(ConfigError, match="nope"):
        run_campaign(load_campaign(path), old, workers=1)
    assert (old / MANIFEST).read_text() == manifest
    assert (old / "report.md").read_text() == "old report"


def test_folders_of_one_kind_are_not_reused_by_another(tmp_path, tiny_run, tiny_ds):
    from study.campaign import load_campaign, run_campaign
    from study.logs.run import run_logs

    _, study_out, _ = tiny_run
    before = {p.name: p.read_bytes() for p in study_out.iterdir() if p.is_file()}
    camp = _bad_campaign(tmp_path, "seed", "1")
    with pytest.raises(OutDirError, match="is a study output folder, not a campaign"):
        run_campaign(load_campaign(camp), study_out, workers=1)
    with pytest.raises(OutDirError, match="is a study output folder, not a log run"):
        run_logs([tmp_path / "x.csv"], tmp_path / "map.toml", study_out)
    with pytest.raises(OutDirError, match="is a study output folder, not a dataset"):
        check_out_dir(study_out, "dataset")
    ds = save_dataset(tiny_ds, tmp_path / "DS")
    with pytest.raises(OutDirError, match="is a dataset folder, not a study"):
        check_out_dir(ds, "study")
    assert {p.name: p.read_bytes() for p in study_out.iterdir() if p.is_file()} == before


def test_identify_and_export_do_not_overwrite_a_file(tmp_path, tiny_ds, capsys):
    target = tmp_path / "mine.toml"
    target.write_text("keep")
    assert identify_main(["--data", str(tmp_path / "nope"), "--out", str(target)]) == 2
    assert "exists; refusing to overwrite it (give --force" in capsys.readouterr().err
    assert target.read_text() == "keep"
    res = runner.invoke(app, ["export", "lstm", "--out", str(target)])
    assert "exists; refusing to overwrite" in _one_line_error(res)
    assert target.read_text() == "keep"
    res = runner.invoke(app, ["export", "lstm", "--out", str(tmp_path)])
    assert "is a folder; expected the path of a file" in _one_line_error(res)


# --- tracebacks instead of errors ------------------------------------------------------------
def _identify_err(argv, capsys) -> str:
    assert identify_main(argv) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


def test_identify_errors_are_one_line(tmp_path, tiny_ds, capsys):
    no_vy = Dataset(tiny_ds.runs, tiny_ds.samples.drop(columns=["true_vy"]), {})
    nan_vy = Dataset(tiny_ds.runs, tiny_ds.samples.copy(), {})
    nan_vy.samples.loc[10:20, "true_vy"] = np.nan
    flipped = Dataset(tiny_ds.runs, tiny_ds.samples.copy(), {})
    flipped.samples["steering_wheel_angle"] *= -1.0  # forces and slips of opposite signs
    for name, ds in (("novy", no_vy), ("nanvy", nan_vy), ("flipped", flipped)):
        save_dataset(ds, tmp_path / name)
    assert "no true_vy column" in _identify_err(["--data", str(tmp_path / "novy")], capsys)
    assert "true_vy has 11 non-finite value(s)" in _identify_err(
        ["--data", str(tmp_path / "nanvy")], capsys)
    assert "cannot be fitted (Initial guess is outside of provided bounds)" in _identify_err(
        ["--data", str(tmp_path / "flipped")], capsys)
    assert "is not a folder" in _identify_err(["--data", str(tmp_path / "gone")], capsys)
    assert "grid 'nope' unknown" in _identify_err(["--grid", "nope"], capsys)
    assert "vehicle preset 'nope' unknown" in _identify_err(["--vehicle", "nope"], capsys)
    with pytest.raises(IdentificationError):  # --debug: the exception itself
        identify_main(["--data", str(tmp_path / "flipped"), "--debug"])


def test_cache_that_cannot_be_a_folder_is_refused_before_the_simulation(tmp_path,
                                                                       tiny_study_file):
    afile = tmp_path / "cache.txt"
    afile.write_text("x")
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", "--config", str(tiny_study_file), "--out", str(out),
                              "--cache", str(afile), "-q"])
    assert f"--cache: {afile} is a file" in _one_line_error(res)
    res = runner.invoke(app, ["run", "--config", str(tiny_study_file), "--out", str(out),
                              "--cache", "/proc/study-cache", "-q"])
    assert "--cache: /proc/study-cache cannot be created: /proc is not writable" in \
        _one_line_error(res)
    assert afile.read_text() == "x" and not out.exists()


def test_cache_with_log_is_refused(tmp_path):
    res = runner.invoke(app, ["run", "--log", str(tmp_path / "a.csv"), "--map",
                              str(tmp_path / "m.toml"), "--cache", str(tmp_path / "c")])
    assert "--cache goes with a study or a campaign" in _one_line_error(res)


def test_config_naming_a_folder_is_one_line(tmp_path):
    res = runner.invoke(app, ["run", "--config", str(tmp_path), "--out", str(tmp_path / "o")])
    assert "--config: " in _one_line_error(res) and "is a folder" in res.output


def test_a_scheduler_that_does_not_answer_fails_fast(tmp_path, tiny_study_file, monkeypatch):
    monkeypatch.setattr(execute, "SCHEDULER_TIMEOUT_S", 1.0, raising=False)
    res = runner.invoke(app, ["run", "--config", str(tiny_study_file), "--out",
                              str(tmp_path / "o"), "--scheduler", "tcp://127.0.0.1:9", "-q"])
    assert "--scheduler: no Dask scheduler answers at 'tcp://127.0.0.1:9' within 1 s" in \
        _one_line_error(res)
    assert not (tmp_path / "o").exists()


def test_simulate_through_a_symlink_to_a_dataset(tmp_path, tiny_ds, monkeypatch):
    from vehicle import simulate

    # The folder handling is under test, not the simulation: the tiny dataset stands in.
    monkeypatch.setattr(simulate, "simulate", lambda *a, **k: Dataset(tiny_ds.runs,
                                                                      tiny_ds.samples, {}))
    real = save_dataset(tiny_ds, tmp_path / "real")
    link = tmp_path / "link"
    link.symlink_to(real)
    res = runner.invoke(app, ["simulate", "--grid", "test-small", "--out", str(link), "-q"])
    assert res.exit_code == 0, res.output
    assert link.is_symlink() and load_dataset(link).attrs["grid"] == "test-small"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


def test_a_training_error_is_one_line(tmp_path, monkeypatch):
    from estimators.lstm.train import TrainingError
    from study import training

    def refuse(*args, **kwargs):
        raise TrainingError(f"{tmp_path} holds the state of another training")

    monkeypatch.setattr(training, "train_learned_checkpoint", refuse)
    res = runner.invoke(app, ["train", "--learned", "ffn", "--data", str(tmp_path), "--out",
                              str(tmp_path / "ck")])
    assert _one_line_error(res) == f"error: {tmp_path} holds the state of another training"


def test_any_error_is_one_line_and_debug_shows_it(tmp_path, monkeypatch):
    from study import config

    def broken(*args, **kwargs):
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(config, "load_study", broken)
    res = runner.invoke(app, ["run", "--study", "reference", "--out", str(tmp_path / "o")])
    assert _one_line_error(res) == ("error: RuntimeError: boom; second line (run with --debug "
                                    "for the traceback)")
    res = runner.invoke(app, ["--debug", "run", "--study", "reference", "--out",
                              str(tmp_path / "o")])
    assert isinstance(res.exception, RuntimeError)


# --- Python API ------------------------------------------------------------------------------
def test_run_on_dataset_checks_its_inputs(tmp_path, tiny_ds):
    with pytest.raises(UnknownParameterError, match="ekf: unknown parameter"):
        run_on_dataset(tiny_ds, ["ekf"], tmp_path / "a", params={"ekf": {"muu": 1}}, workers=1)
    stray = Dataset(tiny_ds.runs[tiny_ds.runs["run_id"] == 0], tiny_ds.samples, {})
    with pytest.raises(ValueError, match="run_id 1 is not in dataset.runs"):
        run_on_dataset(stray, ["kinematic"], tmp_path / "b", workers=1)
    with pytest.raises(TypeError, match="expected a vehicle.dataset.Dataset .* got DataFrame"):
        run_on_dataset(tiny_ds.samples, ["kinematic"], tmp_path / "c", workers=1)
    assert not any((tmp_path / n).exists() for n in "abc")


# --- logs and roads --------------------------------------------------------------------------
MAP = """
[time]
column = "time"
unit = "s"
[channels]
vx = { column = "speed", unit = "m/s" }
ay = { column = "ay", unit = "m/s^2" }
yaw_rate = { column = "r", unit = "rad/s" }
"""


def _log(tmp_path: Path, n: int, header: str = "time,speed,ay,r") -> tuple[Path, Path]:
    t = np.arange(n) / 200.0
    rows = "\n".join(f"{ti:.4f},20.0,0.5,0.02" + (",9.0" if header.count(",") == 4 else "")
                     for ti in t)
    log = tmp_path / "log.csv"
    log.write_text(header + "\n" + rows + "\n")
    cmap = tmp_path / "map.toml"
    cmap.write_text(MAP)
    return log, cmap


def test_a_mapped_column_given_twice_is_refused(tmp_path):
    log, cmap = _log(tmp_path, 400, "time,speed,ay,r,ay")
    with pytest.raises(LogError, match=r"column 'ay' for channels.ay appears 2 times in the "
                                       r"file \(columns 3, 5\)"):
        import_logs([log], load_map(cmap), load_vehicle("sedan_d"))


def test_a_log_of_a_few_samples_is_not_a_cell(tmp_path):
    log, cmap = _log(tmp_path, 4)
    with pytest.raises(LogError, match=r"the log holds 4 samples .*at least 0.1 s"):
        import_logs([log], load_map(cmap), load_vehicle("sedan_d"))


def test_a_friction_step_after_the_record_is_refused(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(textwrap.dedent("""
        name = "s"
        [[scenario]]
        manoeuvre = "jturn"
        direction = "left"
        speed_kmh = 60.0
        mu = 1.0
        duration_s = 6.0
        road = { mu_step_to = 0.3, mu_step_at_s = 8.0 }
    """))
    with pytest.raises(ConfigError, match=r"scenario\[0\].road.mu_step_at_s: expected a time "
                                          r"within the record, 0 <= t < 6 \[s\].*got 8"):
        load_study(path)
    assert load_study(_ok(tmp_path)).cells[0].scenario.road.mu_step_at_s == 5.0


def _ok(tmp_path: Path) -> Path:
    path = tmp_path / "ok.toml"
    path.write_text(textwrap.dedent("""
        name = "ok"
        [[scenario]]
        manoeuvre = "jturn"
        direction = "left"
        speed_kmh = 60.0
        mu = 1.0
        duration_s = 6.0
        road = { mu_step_to = 0.3, mu_step_at_s = 5.0 }
    """))
    return path


@pytest.mark.parametrize("module, entry, argv, says", [
    ("study.identify", "main", ["--grdi", "smoke"], "unrecognized arguments: --grdi smoke"),
    ("study.oracle", "main", ["nope"], "vehicle preset 'nope' unknown"),
    ("study.training_data", "main", ["nope", "--out", "OUT"], "data campaign 'nope' not found"),
    ("study.tuning_data", "main", [], "the following arguments are required: out"),
    ("study.training", "_select_main", ["--data", "GONE", "aekf"],
     "candidate 'aekf': expected LABEL=NAME"),
    ("study.training", "_select_main", ["--data", "GONE", "a=ekf"], "missing"),
    ("estimators.tuning", "main", ["GONE"], "GONE/samples.parquet"),
    ("estimators.learned.lovo", "main", ["bad"], "dataset 'bad': expected NAME=FOLDER"),
    ("estimators.learned.train", "main", ["--data", "GONE", "--out", "OUT"],
     "GONE/samples.parquet"),
])
def test_every_python_m_entry_point_says_one_line(module, entry, argv, says, tmp_path, capsys):
    """A bad argument or a missing input gives one ``error:`` line and status 2 from every
    ``python -m`` tool (they printed argparse's usage block or a traceback)."""
    import importlib

    argv = [a.replace("GONE", str(tmp_path / "gone")).replace("OUT", str(tmp_path / "out"))
            for a in argv]
    assert getattr(importlib.import_module(module), entry)(argv) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    assert says.replace("GONE", str(tmp_path / "gone")) in lines[0]
    assert not (tmp_path / "out").exists()


def test_tuning_does_not_overwrite_a_users_file(tmp_path, capsys):
    """``python -m estimators.tuning DATA --out FILE`` replaced any file, non-atomically."""
    from estimators.tuning import main as tuning_main

    mine = tmp_path / "notes.toml"
    mine.write_text("mine")
    assert tuning_main([str(tmp_path / "gone"), "--out", str(mine)]) == 2
    assert "--out: " in capsys.readouterr().err and mine.read_text() == "mine"
    assert tuning_main([str(tmp_path / "gone"), "--out", str(tmp_path)]) == 2
