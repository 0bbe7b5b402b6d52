"""The README's "bring your own log" walkthrough, run as written on the CarMaker example, with
injected steering glitches and a channel map that does not know the road friction."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import numpy as np
import pandas as pd
from typer.testing import CliRunner

from study.cli import app
from vehicle.params import load_vehicle

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"


def _walkthrough_args() -> list[str]:
    """The first ``study run --log`` command of the README's Logs section, as arguments."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Logs from real cars"):]
    block = re.search(r"```\n(study run --log .*?)\n```", section, re.S).group(1)
    args = shlex.split(block.replace("\\\n", " "))
    assert args[:2] == ["study", "run"]
    return args[1:]


def _swap(args: list[str], option: str, value: str) -> list[str]:
    out = list(args)
    out[out.index(option) + 1] = value
    return out


def test_readme_walkthrough_with_glitches_and_no_friction(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # the README's paths are relative to the repository
    args = _walkthrough_args()
    log = Path(args[args.index("--log") + 1])
    vehicle = load_vehicle(args[args.index("--vehicle") + 1])
    # Three logger glitches of 27,900 deg at the steering wheel, on both front wheels.
    raw = pd.read_csv(log)
    rows = [700, 1600, 2100]
    for col in ("Car.SteerAngleFL", "Car.SteerAngleFR"):
        raw.loc[rows, col] = np.radians(27_900.0) / vehicle.steering_ratio
    glitched = tmp_path / log.name
    raw.to_csv(glitched, index=False)
    # The map without [run] mu: friction unknown, as in most real logs.
    map_text = Path(args[args.index("--map") + 1]).read_text()
    assert "\nmu = 0.9\n" in map_text
    no_mu = tmp_path / "map.toml"
    no_mu.write_text(map_text.replace("\nmu = 0.9\n", "\n"))

    runner = CliRunner()
    clean = runner.invoke(app, [*_swap(args, "--out", str(tmp_path / "clean")), "-q",
                                "--workers", "1"])
    assert clean.exit_code == 0, clean.output
    bad_args = _swap(_swap(_swap(args, "--log", str(glitched)), "--map", str(no_mu)),
                     "--out", str(tmp_path / "out"))
    res = runner.invoke(app, [*bad_args, "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "Traceback" not in res.output
    # The glitches are found, reported with count and times, and marked missing.
    assert re.search(r"warning: .*steering_wheel_angle.*3 sample\(s\) at t = 7\.001, 16\.001, "
                     r"21\.001 s; marked as missing", res.output), res.output
    report = (tmp_path / "out" / "report.md").read_text()
    assert "3 sample(s) at t = 7.001, 16.001, 21.001 s; marked as missing" in report
    # One row per segment, the estimators as columns (the appendix), no speed x mu grid.
    appendix = (tmp_path / "out" / "appendix.md").read_text()
    header = next(ln for ln in appendix.splitlines() if ln.startswith("| cell | "))
    assert sorted(h.strip() for h in header.strip("|").split("|")[1:]) == [
        "ekf", "kinematic", "luenberger"]  # best first
    assert "| lc_turning/lane change |" in appendix and "km/h ×" not in report + appendix
    assert (tmp_path / "out" / "figures" / "vy_lc_turning.png").is_file()
    # With the glitches marked missing the estimates are those of the clean log to within
    # a few mm/s (27,900 deg on three samples took the observers' RMSE x150 before).
    m_clean = pd.read_csv(tmp_path / "clean" / "metrics.csv")
    m_bad = pd.read_csv(tmp_path / "out" / "metrics.csv")
    key = ["estimator", "cell"]
    a = m_clean[m_clean["metric"] == "rmse_vy"].set_index(key)["value"]
    b = m_bad[m_bad["metric"] == "rmse_vy"].set_index(key)["value"]
    assert np.isfinite(b).all() and (b < 0.05).all()
    np.testing.assert_allclose(b.sort_index(), a.sort_index(), atol=5e-3)
    # Friction unknown: the cells carry NaN and nothing fails on it.
    assert m_bad["mu"].isna().all() and m_bad["error"].isna().all()
