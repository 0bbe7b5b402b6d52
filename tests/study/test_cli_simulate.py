"""`study simulate`: writes a loadable dataset folder; bad options give clear errors."""

from __future__ import annotations

from typer.testing import CliRunner

from study.cli import app
from vehicle.dataset import load_dataset

runner = CliRunner()


def test_simulate_writes_dataset(tmp_path):
    out = tmp_path / "smoke"
    res = runner.invoke(app, ["simulate", "--grid", "smoke", "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    ds = load_dataset(out)
    assert len(ds.runs) == 2
    assert len(ds.samples) == 2 * (4 * 200 + 1)
    assert ds.attrs["hash"] and ds.attrs["vehicle"] == "sedan_d"
    # The grid's name travels with the data (a checkpoint's training-data fingerprint
    # records it as the generator that a study compares against).
    assert ds.attrs["grid"] == "smoke"


def test_simulate_unknown_grid(tmp_path):
    res = runner.invoke(app, ["simulate", "--grid", "nope", "--out", str(tmp_path / "x")])
    assert res.exit_code == 2
    assert "grid 'nope' unknown" in res.output
    assert not (tmp_path / "x").exists()
