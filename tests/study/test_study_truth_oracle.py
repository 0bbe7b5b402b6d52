"""An oracle variant told each cell's truth (``params = { mu_nominal = "cell.mu" }``, issue 18):
the bound the friction-adaptive filter is compared with, labelled an oracle wherever reported."""

from __future__ import annotations

import dataclasses
import textwrap
from pathlib import Path

import numpy as np
import pytest

from estimators.registry import get_class
from study.cache import StudyCache
from study.config import Cell, cell_truth, load_study
from study.export_c import check_classical, classical_names
from study.report import ORACLE_MARK, ORACLE_NOTE, truth_note, write_report
from study.runner import run_on_dataset, run_study
from study.simulation import simulate_cached
from study.tasks import EstimatorEntry
from tests.study.conftest import TINY_CELLS
from vehicle.config import ConfigError
from vehicle.manoeuvres import Scenario
from vehicle.road import Road

VARIANT = """
[estimator_variants.ekf_true_mu]
estimator = "ekf"
oracle = true
params = { mu_nominal = "cell.mu" }
"""
STUDY = """
name = "truth"
estimators = ["ekf", "ekf_true_mu"]
""" + VARIANT + TINY_CELLS
KEY = "estimator_variants.ekf_true_mu.params.mu_nominal"


def _study(tmp_path: Path, text: str = STUDY):
    path = tmp_path / "truth.toml"
    path.write_text(textwrap.dedent(text))
    return load_study(path)


def test_a_cell_value_is_parsed_as_such(tmp_path):
    v = _study(tmp_path).estimator_variants["ekf_true_mu"]
    assert (v.estimator, v.oracle, v.params, v.cell_params) == ("ekf", True, {},
                                                                 {"mu_nominal": "mu"})


@pytest.mark.parametrize(("old", "new", "expected"), [
    ("oracle = true\n", "", rf"{KEY}: 'cell.mu' hands the estimator the cell's true road "
                            r"friction .*expected oracle = true"),
    ("oracle = true\n", "oracle = false\n", rf"{KEY}: 'cell.mu' hands .*oracle = true"),
    ('"cell.mu"', '"cell.xyz"', rf"{KEY}: unknown cell quantity 'cell.xyz'; known: cell.mu$"),
    ('"cell.mu"', '"cell."', rf"{KEY}: unknown cell quantity 'cell.'; known: cell.mu$"),
])
def test_bad_cell_values_are_refused_naming_the_key(tmp_path, old, new, expected):
    assert old in STUDY
    with pytest.raises(ConfigError, match=expected) as exc:
        _study(tmp_path, STUDY.replace(old, new))
    assert "\n" not in str(exc.value)


def test_a_friction_step_gives_the_friction_before_the_step():
    road = Road(mu_step_to=0.3, mu_step_at_s=3.0)
    cell = Cell(name="step", scenario=Scenario(manoeuvre="jturn", speed_kmh=40, mu=0.9,
                                               road=road))
    assert cell_truth(cell) == {"mu": 0.9}


def test_each_cell_gets_its_own_friction(tmp_path, primed_cache):
    st = _study(tmp_path)
    # The same EKF built with mu_nominal 0.5: what the variant must equal in the mu 0.5 cell.
    fixed = EstimatorEntry(name="ekf_mu05", cls=get_class("ekf"), params={"mu_nominal": 0.5})
    out = tmp_path / "out"
    res = run_study(st, out, cache_dir=primed_cache, workers=1,
                    estimators=["ekf", "ekf_true_mu", fixed])
    assert len(res.failures) == 0
    cells = dict(zip(res.cells["mu"], res.cells["cell"], strict=True))
    lo, hi = cells[0.5], cells[1.0]
    assert res.provenance["cell_params"] == {
        "ekf_true_mu": {lo: {"mu_nominal": 0.5}, hi: {"mu_nominal": 1.0}}}
    prov = res.provenance["estimators"]["ekf_true_mu"]
    assert prov["oracle"] is True and prov["params"]["mu_nominal"] == "cell.mu"
    assert prov["cell_params"] == {"mu_nominal": "mu"}
    est = res.estimates.set_index(["estimator", "cell"])

    def vy(name, cell):
        return est.loc[(name, cell), "vy"].to_numpy()

    # Bit for bit the fixed-mu EKF of each cell's friction (the study's ekf is mu_nominal 1).
    np.testing.assert_array_equal(vy("ekf_true_mu", lo), vy("ekf_mu05", lo))
    np.testing.assert_array_equal(vy("ekf_true_mu", hi), vy("ekf", hi))
    assert not np.array_equal(vy("ekf_true_mu", lo), vy("ekf", lo))
    # The report labels it an oracle, with the note of a truth-told variant (not the
    # plant-parameter one: no such variant here), and does not rank it.
    text = write_report(res, out, workers=1).read_text()
    assert f"ekf_true_mu {ORACLE_MARK}" in text
    assert truth_note(res) in text and "the cell's true road friction" in text
    assert ORACLE_NOTE not in text
    assert "Told each cell's truth" in text
    assert (f"| ekf_true_mu {ORACLE_MARK}: each cell's value | `mu_nominal` = 0.5 in {lo}; "
            f"`mu_nominal` = 1 in {hi} |") in text
    # A rerun is served from the cache, one entry per cell value.
    again = run_study(st, tmp_path / "again", cache_dir=primed_cache, workers=1,
                      estimators=["ekf", "ekf_true_mu", fixed])
    assert again.stats["estimated"] == 0
    # A cell whose road has no single friction is named in the note.
    stepped = dataclasses.replace(res, cells=res.cells.assign(
        road_mu_step_to=[0.3 if c == lo else np.nan for c in res.cells["cell"]]))
    assert f"({lo}): the variant is given the friction before the step" in truth_note(stepped)


def test_outside_a_study_the_variant_is_refused(tmp_path, tiny_run):
    st = _study(tmp_path)
    _, _, cache = tiny_run
    ds, _, _ = simulate_cached(st, StudyCache(cache), workers=1)
    with pytest.raises(ValueError, match="'ekf_true_mu' is given each cell's mu"):
        run_on_dataset(ds, ["ekf_true_mu"], tmp_path / "logs", variants=st.estimator_variants,
                       cache_dir=tmp_path / "c", workers=1)


def test_not_exported_to_c(tmp_path):
    st = _study(tmp_path)
    assert "ekf_true_mu" not in classical_names(st)
    with pytest.raises(ConfigError, match="'ekf_true_mu' is an oracle given each cell's"):
        check_classical(st, "ekf_true_mu")


@pytest.mark.parametrize("name", ["reference", "limit"])
def test_shipped_studies_have_the_mu_oracle(name):
    v = load_study(name).estimator_variants["ekf_true_mu"]
    assert (v.estimator, v.oracle, v.cell_params) == ("ekf", True, {"mu_nominal": "mu"})
