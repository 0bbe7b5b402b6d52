"""Nothing a user has is lost: output folders, estimator names, worker counts, locks (issue 12)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from study.cli import app
from study.outdir import LOCK_FILE, MANIFEST, OutDirError, OutDirLock, check_out_dir
from study.runner import run_study

runner = CliRunner()


def _user_folder(root: Path) -> Path:
    """A folder of the user's: a thesis and a data file in a subfolder."""
    root.mkdir()
    (root / "thesis.txt").write_text("chapter 1")
    (root / "sub").mkdir()
    (root / "sub" / "data.csv").write_text("a,b\n1,2\n")
    return root


def _intact(root: Path) -> bool:
    return ((root / "thesis.txt").read_text() == "chapter 1"
            and (root / "sub" / "data.csv").read_text() == "a,b\n1,2\n")


def _one_line_error(res) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2, res.output
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    assert "Traceback" not in res.output
    return lines[0]


def test_simulate_refuses_a_folder_that_is_not_a_dataset(tmp_path):
    folder = _user_folder(tmp_path / "mine")
    res = runner.invoke(app, ["simulate", "--grid", "test-small", "--out", str(folder), "-q"])
    msg = _one_line_error(res)
    assert str(folder) in msg and "not a dataset folder" in msg
    assert _intact(folder) and sorted(p.name for p in folder.iterdir()) == ["sub", "thesis.txt"]


def test_simulate_refuses_a_file_and_never_moves_it(tmp_path):
    target = tmp_path / "notes.txt"
    target.write_text("keep me")
    res = runner.invoke(app, ["simulate", "--grid", "test-small", "--out", str(target), "-q"])
    assert "is a file" in _one_line_error(res)
    assert target.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]  # no .notes.txt.old


def test_a_dataset_folder_and_an_empty_one_may_be_written(tmp_path):
    (tmp_path / "empty").mkdir()
    assert check_out_dir(tmp_path / "empty", "dataset") == tmp_path / "empty"
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "dataset.json").write_text("{}")
    (ds / "samples.parquet").write_bytes(b"")
    assert check_out_dir(ds, "dataset") == ds
    # A dataset folder is not a study output folder, and a user's folder is neither.
    with pytest.raises(OutDirError, match="not a study output folder"):
        check_out_dir(ds, "run")


def _used_run_folder(tmp_path: Path, tiny_run) -> Path:
    """A copy of the tiny study's outputs: a folder a run wrote before."""
    _, out, _ = tiny_run
    folder = tmp_path / "used"
    folder.mkdir()
    for name in ("metrics.csv", "metrics.parquet", "estimates.parquet", "report.md", MANIFEST):
        (folder / name).write_bytes((out / name).read_bytes())
    return folder


@pytest.mark.parametrize(("value", "expected"), [
    ("", "--estimators: empty list"),
    (" , ", "--estimators: empty list"),
    ("ekf,,ukf", "--estimators: empty name"),
    ("ekf,ekf", "--estimators: 'ekf' is given more than once"),
    ("ekf,nope", "--estimators: unknown estimator 'nope'; known estimators: "),
])
def test_bad_estimator_lists_are_refused_before_anything_is_written(
        tmp_path, tiny_run, tiny_study_file, value, expected):
    folder = _used_run_folder(tmp_path, tiny_run)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    res = runner.invoke(app, ["run", "--config", str(tiny_study_file), "--out", str(folder),
                              "--estimators", value, "-q"])
    assert expected in _one_line_error(res)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before


@pytest.mark.parametrize("workers", ["0", "-3"])
def test_workers_below_one_are_refused(tmp_path, tiny_study_file, workers):
    res = runner.invoke(app, ["run", "--config", str(tiny_study_file), "--out",
                              str(tmp_path / "o"), "--workers", workers, "-q"])
    assert f"--workers: expected an integer >= 1 (worker processes), got {workers}" in \
        _one_line_error(res)
    assert not (tmp_path / "o").exists()


def test_run_refuses_a_users_folder_and_a_file_before_simulating(tmp_path, tiny_study,
                                                                 tiny_study_file):
    folder = _user_folder(tmp_path / "mine")
    cache = tmp_path / "cache"
    with pytest.raises(OutDirError, match=f"{folder} is not empty and is not a study output"):
        run_study(tiny_study, folder, cache_dir=cache, workers=1)
    assert _intact(folder) and not cache.exists()  # refused before the simulation
    target = tmp_path / "file.md"
    target.write_text("x")
    res = runner.invoke(app, ["run", "--config", str(tiny_study_file), "--out", str(target),
                              "-q"])
    assert f"--out: {target} is a file" in _one_line_error(res)
    assert target.read_text() == "x"


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc (read-only)")
def test_an_unwritable_out_is_refused_before_any_work(tmp_path, tiny_study_file):
    # /proc refuses new entries even to root, so this holds whoever runs the tests.
    res = runner.invoke(app, ["run", "--config", str(tiny_study_file), "--out",
                              "/proc/study-out", "--cache", str(tmp_path / "c"), "-q"])
    assert "--out: /proc/study-out cannot be created: /proc is not writable" in \
        _one_line_error(res)
    assert not (tmp_path / "c").exists()


def test_a_second_run_into_a_locked_folder_is_refused(tmp_path, tiny_study_file):
    out = tmp_path / "o"
    with OutDirLock(out):
        res = runner.invoke(app, ["run", "--config", str(tiny_study_file), "--out", str(out),
                                  "-q"])
        msg = _one_line_error(res)
        assert f"{out} is in use by another run (process {os.getpid()}" in msg
    assert not out.exists()  # the lock made the folder and took it away again


def test_a_stale_lock_is_taken_over(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    # A process that has exited: its pid cannot be alive.
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    import socket

    (out / LOCK_FILE).write_text(json.dumps({"pid": int(proc.stdout), "host":
                                             socket.gethostname()}))
    with OutDirLock(out) as lock:
        assert json.loads(lock.path.read_text())["pid"] == os.getpid()
    assert not (out / LOCK_FILE).exists()


def test_outputs_carry_a_manifest_that_marks_the_folder(tiny_run):
    _, out, _ = tiny_run
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["estimators"] == ["kinematic", "ekf"]
    assert set(manifest["files"]) == {"metrics.csv", "metrics.parquet", "estimates.parquet"}
    assert check_out_dir(out, "run") == out
