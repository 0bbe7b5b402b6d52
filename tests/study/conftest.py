"""Shared fixtures of the study tests: one tiny study, simulated once per session."""

from __future__ import annotations

import shutil
import textwrap

import pytest

#: The cells and warm-up of every tiny study in these tests: two 4 s J-turns (mu 0.5 and 1).
TINY_CELLS = """[grid]
manoeuvre = "jturn"
direction = "left"
speeds_kmh = [40.0]
mu = [0.5, 1.0]
steering_wheel_angle_deg = 60.0
duration_s = 4.0
[warmup]
exclude_s = 1.0
"""

TINY = """
name = "tiny"
description = "two short J-turn cells"
estimators = ["kinematic", "ekf"]
""" + TINY_CELLS


@pytest.fixture(scope="session")
def tiny_study_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("study") / "tiny.toml"
    path.write_text(textwrap.dedent(TINY))
    return path


@pytest.fixture(scope="session")
def tiny_study(tiny_study_file):
    from study.config import load_study

    return load_study(tiny_study_file)


@pytest.fixture(scope="session")
def tiny_run(tiny_study, tmp_path_factory):
    """The tiny study run once, in-process; returns (result, out_dir, cache_dir)."""
    from study.report import write_report
    from study.runner import run_study

    out = tmp_path_factory.mktemp("tiny_out")
    result = run_study(tiny_study, out, workers=2)
    write_report(result, out)
    return result, out, out / ".cache"


@pytest.fixture()
def primed_cache(tiny_run, tmp_path):
    """A fresh cache folder holding only the tiny study's simulated dataset (no estimates)."""
    _, _, cache = tiny_run
    dst = tmp_path / "cache"
    shutil.copytree(cache / "datasets", dst / "datasets")
    return dst
