"""The report: who wins where first, findings in words, provenance, a clean checkout."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import matplotlib.image as mimage
import numpy as np
import pandas as pd
import pytest

from study.config import ScoringPolicy, WarmupPolicy
from study.figures import MAX_WIDTH_PX
from study.outputs import TIMINGS_CSV, TIMINGS_MD
from study.report import (
    APPENDIX,
    MAX_FINDINGS,
    friction_use,
    provenance_section,
    regimes,
    winners_table,
    write_report,
)
from study.runner import run_study
from vehicle.params import GRAVITY_M_S2

ROOT = Path(__file__).parents[2]
REFERENCE = ROOT / "reports" / "reference"
#: Most lines of the reference report (issue 20).
MAX_LINES = 400


def _first_table(text: str) -> list[str]:
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("|"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")),
               len(lines))
    return lines[start:end]


def test_the_first_screen_is_one_table_a_heat_map_and_few_findings(tiny_run):
    result, out, _ = tiny_run
    text = (out / "report.md").read_text()
    assert len(text.splitlines()) <= MAX_LINES
    table = _first_table(text)
    assert table[0].startswith("| estimator | all 2 cells |") and "μ 0.5" in table[0]
    assert table[-1].startswith("| **winner** |") and "**ekf**" in table[-1]
    head = text.split("## Findings")[0]
    assert head.count("\n|---") == 1  # one table before the findings ...
    assert "figures/nrmse_heatmap.png" in head  # ... then the heat map
    assert "friction use" in head  # the regimes are defined
    findings = re.findall(r"^\d+\. ", text.split("## Findings")[1].split("\n## ")[0], re.M)
    assert 0 < len(findings) <= MAX_FINDINGS
    # The detail is in the appendix, the timings in their own file.
    appendix = (out / APPENDIX).read_text()
    assert "<!-- metric: rmse_vy -->" in appendix and "<!-- metric:" not in text
    assert "us_per_step" not in appendix and "µs" not in text
    assert "<!-- metric: us_per_step -->" in (out / TIMINGS_MD).read_text()


def _result(cells, values, oracle=(), truth=None, failures=None):
    """A result holding just what the first table reads: ``values[(estimator, cell)]``."""
    names = list(dict.fromkeys(n for n, _ in values))
    c = pd.DataFrame(cells, columns=["cell", "speed_kmh", "mu"])
    where = {r.cell: r for r in c.itertuples()}
    metrics = pd.DataFrame([(n, cell, where[cell].speed_kmh, where[cell].mu, "rmse_vy", v)
                            for (n, cell), v in values.items()],
                           columns=["estimator", "cell", "speed_kmh", "mu", "metric", "value"])
    return SimpleNamespace(
        cells=c, metrics=metrics, truth=truth if truth is not None else pd.DataFrame(
            columns=["cell", "t", "true_vy", "speed"]),
        estimators=[SimpleNamespace(name=n, oracle=n in oracle) for n in names],
        failures=failures if failures is not None else pd.DataFrame(
            columns=["estimator", "cell", "error"]),
        warmup=WarmupPolicy(exclude_s=1.0), scoring=ScoringPolicy(), provenance={})


def _steady_truth(cell, yaw_rate, speed, n=401, dt=0.01):
    t = np.arange(n) * dt
    return pd.DataFrame({"cell": cell, "t": t, "true_vy": 0.1, "speed": speed,
                         "true_yaw_rate": np.where(t < 0.5, 9.0, yaw_rate)})


def test_friction_use_and_the_regimes_follow_the_truth():
    """Steady turns: ay = yaw rate * vx; the warm-up (a wild 9 rad/s) is not scored."""
    cells = [("slow", 30.0, 1.0), ("lin", 70.0, 1.0), ("lim", 70.0, 0.3), ("mid", 70.0, 0.5)]
    truth = pd.concat([_steady_truth("slow", 0.5, 8.0), _steady_truth("lin", 0.1, 19.0),
                       _steady_truth("lim", 0.15, 19.0), _steady_truth("mid", 0.18, 19.0)])
    res = _result(cells, {("a", c): 1.0 for c, *_ in cells}, truth=truth)
    use = friction_use(res)
    assert use["lin"] == pytest.approx(0.1 * 19.0 / GRAVITY_M_S2)
    assert use["lim"] == pytest.approx(0.15 * 19.0 / (0.3 * GRAVITY_M_S2))
    regs = {r.label: r.cells for r in regimes(res)}
    assert regs["low speed"] == ("slow",)
    assert regs["linear range"] == ("lin",)  # 0.19 < 0.5
    assert regs["near the limit"] == ("lim",)  # 0.97 >= 0.9
    assert "mid" not in {*regs["linear range"], *regs["near the limit"]}  # 0.70
    assert regs["μ 1"] == ("slow", "lin")


def test_the_winner_of_each_column_is_the_lowest_non_oracle_mean():
    cells = [("a", 30.0, 0.5), ("b", 30.0, 1.0)]
    values = {("ekf", "a"): 0.2, ("ekf", "b"): 0.4, ("ukf", "a"): 0.3, ("ukf", "b"): 0.1,
              ("ekf_oracle", "a"): 0.01, ("ekf_oracle", "b"): 0.01}
    fails = pd.DataFrame([("ukf", "a", "boom")], columns=["estimator", "cell", "error"])
    res = _result(cells, values, oracle={"ekf_oracle"}, failures=fails)
    regs = regimes(res)
    lines = winners_table(res, regs).splitlines()
    assert lines[0] == "| estimator | all 2 cells | low speed | μ 0.5 | μ 1 |"
    rows = {ln.split("|")[1].strip(): [p.strip() for p in ln.split("|")[2:-1]]
            for ln in lines[2:]}
    assert rows["ekf_oracle †"] == ["0.0100"] * 4  # shown, not ranked
    assert rows["ekf"] == ["**0.3000**", "**0.3000**", "**0.2000**", "0.4000"]
    assert rows["ukf"][:3] == ["FAILED"] * 3 and rows["ukf"][3] == "**0.1000**"
    assert rows["**winner**"] == ["**ekf**", "**ekf**", "**ekf**", "**ukf**"]


def test_a_checkpoint_trained_on_a_shipped_data_campaign_is_so_by_design():
    fleet = [{"hash": str(i) * 64, "n_runs": 50, "what": "fleet_train"} for i in range(3)]
    other = [{"hash": "9" * 64, "n_runs": 440, "what": "/tmp/s3/jturn"}]
    verdict = {"trained_on": "1" * 64, "matches": False, "by": "source hash",
               "detail": "none of its 3 training datasets is the grid"}
    result = SimpleNamespace(stats={}, provenance={
        "training_data": {"grid": "train", "grid_hash": "a" * 64,
                          "estimators": {"portable": verdict, "lstm": dict(verdict)}},
        "estimators": {"portable": {"provenance": {"training_sources": fleet}},
                       "lstm": {"provenance": {"training_sources": other}}}})
    text = provenance_section(result)
    line = next(ln for ln in text.splitlines() if ln.startswith("- portable:"))
    assert "trained on fleet_train (by design: not the study's grid)" in line
    assert "DIFFERS" not in line
    assert "**DIFFERS" in next(ln for ln in text.splitlines() if ln.startswith("- lstm:"))


# --- a clean checkout: the committed files are what a rerun writes ----------------------------
def _git_ignored(rel: str) -> bool:
    """Whether ``reports/.gitignore`` (and the root one) leave ``rel`` out."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    return subprocess.run(["git", "check-ignore", "-q", "--no-index", rel], cwd=ROOT,
                          check=False).returncode == 0


def test_gitignore_leaves_out_the_timings_and_keeps_the_report():
    ref = "reports/reference/"
    for name in (TIMINGS_CSV, TIMINGS_MD, "estimates.parquet", ".cache/estimates/x.parquet"):
        assert _git_ignored(ref + name), name
    for name in ("report.md", APPENDIX, "metrics.csv", "metrics.parquet", "study_run.json",
                 "figures/vy_70kmh.png"):
        assert not _git_ignored(ref + name), name


def test_a_rerun_from_scratch_writes_the_same_bytes_but_the_ignored_files(
        tiny_run, tiny_study, tmp_path):
    """Everything recomputed (its own cache): only git-ignored files may differ."""
    _, first, _ = tiny_run
    out = tmp_path / "again"
    write_report(run_study(tiny_study, out, cache_dir=tmp_path / "cache", workers=1), out,
                 workers=1)
    files = sorted(p.relative_to(first).as_posix() for p in first.rglob("*")
                   if p.is_file() and ".cache" not in p.parts)
    assert files == sorted(p.relative_to(out).as_posix() for p in out.rglob("*")
                           if p.is_file() and ".cache" not in p.parts)
    differ = [f for f in files if (first / f).read_bytes() != (out / f).read_bytes()]
    assert TIMINGS_CSV in differ  # the compute cost is timed anew ...
    assert [f for f in differ if not _git_ignored(f"reports/{tiny_study.name}/{f}")] == []


def test_the_committed_reference_report_is_short_and_its_figures_narrow():
    text = (REFERENCE / "report.md").read_text()
    assert len(text.splitlines()) <= MAX_LINES
    head = _first_table(text)[0]
    for regime in ("low speed", "linear range", "near the limit", "μ 0.3", "μ 1"):
        assert regime in head
    assert "trained on fleet_train (by design: not the study's grid)" in text
    widths = {p.name: mimage.imread(p).shape[1] for p in (REFERENCE / "figures").glob("*.png")}
    assert widths and max(widths.values()) <= MAX_WIDTH_PX, widths
    assert "us_per_step" not in set(pd.read_csv(REFERENCE / "metrics.csv")["metric"])


@pytest.mark.slow
def test_a_fresh_clone_stays_clean_after_the_main_command(tmp_path):
    """README's main command (`study run`) in a fresh clone leaves `git status` empty (about
    2 minutes on 2 cores: everything is simulated and estimated), on any machine: its default
    output folder is git-ignored, and it is written there."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    env = {**os.environ, "PYTHONPATH": str(clone)}
    subprocess.run([sys.executable, "-c", "from study.cli import app; app()", "run", "-q"],
                   cwd=clone, env=env, check=True)
    status = subprocess.run(["git", "status", "--porcelain"], cwd=clone, check=True,
                            capture_output=True, text=True).stdout
    assert status == ""
    assert (clone / "out" / "reference" / "report.md").is_file()
