"""Estimator variants and the estimators' own vehicle in a study file (issue 9's comparison)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from study.config import load_study
from study.report import ORACLE_NOTE, write_report
from study.runner import run_study
from tests.study.conftest import TINY_CELLS
from vehicle.config import ConfigError

#: The estimators' single-track file of the simulated car (the plant's own parameters).
ORACLE = Path(__file__).resolve().parents[2] / "estimators/data/vehicles/sedan_d_oracle.toml"
STUDY = """
name = "variants"
estimators = ["kinematic", "ekf", "ekf_oracle"]
estimator_vehicle = "identified.toml"
[estimator_variants.ekf_oracle]
estimator = "ekf"
oracle = true
params = { vehicle = "sedan_d_oracle" }
""" + TINY_CELLS


def _study(tmp_path: Path, text: str = STUDY):
    # The "identified" vehicle: the oracle's, with a heavier car (a parameter error).
    oracle = ORACLE.read_text()
    assert "mass_kg = 1530.0" in oracle
    (tmp_path / "identified.toml").write_text(oracle.replace("mass_kg = 1530.0",
                                                             "mass_kg = 1700.0"))
    path = tmp_path / "variants.toml"
    path.write_text(textwrap.dedent(text))
    return load_study(path)


def test_variants_are_parsed_and_the_estimators_vehicle_is_theirs(tmp_path):
    st = _study(tmp_path)
    assert st.vehicle == "sedan_d"  # what is simulated
    assert st.estimator_vehicle == str((tmp_path / "identified.toml").resolve())
    v = st.estimator_variants["ekf_oracle"]
    assert (v.estimator, v.oracle, v.params) == ("ekf", True, {"vehicle": "sedan_d_oracle"})
    # Without the key the estimators get the simulated car, as before.
    plain = _study(tmp_path, STUDY.replace('estimator_vehicle = "identified.toml"\n', ""))
    assert plain.estimator_vehicle == "sedan_d"


@pytest.mark.parametrize(("old", "new", "expected"), [
    ('estimator = "ekf"', 'estimator = "ekff"', "estimator_variants.ekf_oracle.estimator"),
    ('params = { vehicle = "sedan_d_oracle" }', 'params = { vehicel = "sedan_d" }',
     "estimator_variants.ekf_oracle.params.vehicel: unknown parameter of estimator 'ekf'"),
    ("[estimator_variants.ekf_oracle]", "[estimator_variants.ukf]",
     "estimator_variants.ukf: the label 'ukf' is a registered estimator's name"),
    ('"ekf", "ekf_oracle"]', '"ekf", "ekf_orakel"]', "estimators[2]: unknown estimator"),
])
def test_bad_variants_name_the_key(tmp_path, old, new, expected):
    assert old in STUDY
    with pytest.raises(ConfigError, match=expected.replace("[", r"\[").replace("]", r"\]")):
        _study(tmp_path, STUDY.replace(old, new))


def test_oracle_and_identified_side_by_side(tmp_path, primed_cache):
    st = _study(tmp_path)
    out = tmp_path / "out"
    res = run_study(st, out, cache_dir=primed_cache, workers=1)
    by = {e.name: e for e in res.estimators}
    assert by["ekf"].params["vehicle"] == st.estimator_vehicle and not by["ekf"].oracle
    assert by["ekf_oracle"].params["vehicle"] == "sedan_d_oracle" and by["ekf_oracle"].oracle
    rmse = res.table("rmse_vy")
    assert np.isfinite(rmse.to_numpy()).all() and len(res.failures) == 0
    # The variant's parameters reach the filter: the same EKF with the plant's own parameters
    # gives other numbers than with a 170 kg mass error. (Which is better is not a law: the
    # filters estimate offsets and adapt their noise, and either set is only a model.)
    for cell in res.cells["cell"]:
        assert rmse[("ekf_oracle", cell)] != rmse[("ekf", cell)]
    text = write_report(res, out, workers=1).read_text()
    assert "| ekf_oracle † |" in text or "ekf_oracle †" in text
    assert ORACLE_NOTE in text
    # Both parameter sets are shown, each with its numbers and its source.
    table = text.split("vehicle parameters", 1)[1]
    assert "`sedan_d_oracle`" in table and "cornering_stiffness_front_n_rad" in table
    assert "oracle: derived from the truth plant" in table
    assert res.provenance["estimators"]["ekf_oracle"]["oracle"] is True
    assert res.provenance["estimators"]["ekf"]["oracle"] is False


def test_scoring_table_sets_the_speed_gate(tmp_path):
    st = _study(tmp_path, STUDY + "[scoring]\nmin_speed_kmh = 10.0\n")
    assert st.scoring.min_speed_kmh == 10.0 and st.scoring.min_speed_m_s == pytest.approx(10 / 3.6)
    assert _study(tmp_path).scoring.min_speed_kmh == 5.0  # the default of the field's benchmarks
    with pytest.raises(ConfigError, match=r"scoring\.min_speed_kmh: expected >= 0"):
        _study(tmp_path, STUDY + "[scoring]\nmin_speed_kmh = -1.0\n")


def test_a_studys_variant_can_be_selected_on_the_command_line(tmp_path):
    """``study run --study limit --estimators ekf,ekf_true_mu`` refused the variant
    ("unknown estimator"): the names were checked before the study was loaded. An unknown
    name is still refused in one line before any work."""
    from typer.testing import CliRunner

    from study.cli import app

    res = CliRunner().invoke(app, ["run", "--study", "limit", "--estimators", "ekf,nope",
                                   "--out", str(tmp_path / "o"), "-q"])
    assert res.exit_code != 0
    assert "--estimators: unknown estimator 'nope'; known estimators: " in res.output
    assert "ekf_true_mu" in res.output  # the study's variants are known
    assert not (tmp_path / "o" / "metrics.csv").exists()
