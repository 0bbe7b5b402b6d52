"""Messages and help print literally: bracketed text is content, not rich markup (issue 12)."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from study.cli import app

ROOT = Path(__file__).resolve().parents[2]
LOG = ROOT / "tests/data/carmaker/lc_turning.csv"
MAP = ROOT / "examples/carmaker/map.toml"
VEHICLE = ROOT / "examples/carmaker/vehicle.toml"
runner = CliRunner()


def test_help_keeps_bracketed_units():
    out = runner.invoke(app, ["train", "--help"]).output
    assert "Window length [samples at 200 Hz]." in out


def test_an_error_with_a_bracketed_unit_prints_whole(tmp_path):
    res = runner.invoke(app, ["run", "--log", str(LOG), "--map", str(MAP), "--vehicle",
                              str(VEHICLE), "--min-speed-kmh", "-5", "--out",
                              str(tmp_path / "o")])
    assert res.exit_code == 2
    assert res.output.strip() == ("error: --min-speed-kmh: expected >= 0 and <= 100 [km/h], "
                                  "got -5.0")


def test_a_warning_naming_a_map_table_prints_it(tmp_path):
    # Without segments the log's padding row (all zeros at 30.5 s) is a speed jump; the
    # warning tells how to leave it out: with [[segments]].
    text = MAP.read_text()
    whole = tmp_path / "map.toml"
    whole.write_text(text[:text.index("[[segments]]")])
    res = runner.invoke(app, ["run", "--log", str(LOG), "--map", str(whole), "--vehicle",
                              str(VEHICLE), "--estimators", "kinematic", "--workers", "1",
                              "--out", str(tmp_path / "o"), "-q"])
    assert res.exit_code == 0, res.output
    assert "Leave it out with [[segments]]" in res.output
