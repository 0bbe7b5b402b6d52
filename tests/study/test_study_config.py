"""Study files: the shipped reference study, and clear errors for bad files."""

from __future__ import annotations

import textwrap

import pytest

from study.config import available_studies, load_study
from tests.study.conftest import TINY_CELLS
from vehicle.config import ConfigError
from vehicle.grids import grid

GOOD = """
name = "tiny"
vehicle = "sedan_d"
estimators = ["kinematic", "ekf"]
""" + TINY_CELLS + """[estimator_params.ekf]
mu_nominal = 0.8
process_noise = [0.02, 0.05, 0.02]
"""


def write(tmp_path, text: str):
    p = tmp_path / "study.toml"
    p.write_text(textwrap.dedent(text))
    return p


def test_reference_study_is_the_reference_test_grid():
    assert "reference" in available_studies()
    s = load_study("reference")
    assert s.name == "reference"
    assert s.scenarios == grid("test")
    assert s.vehicle == "sedan_d"
    assert len({c.name for c in s.cells}) == 12
    assert s.warmup.exclude_s == 2.0
    assert len(s.source_sha256) == 64
    # Issue 9: every model-based estimator twice, identified (the study's vehicle name, which
    # for the estimators is the set identified from the training grid) and oracle.
    assert s.estimator_vehicle == "sedan_d"
    oracles = {k: v for k, v in s.estimator_variants.items() if v.oracle and not v.cell_params}
    assert {v.estimator for v in oracles.values()} == {"ekf", "ukf", "linear_kf", "luenberger",
                                                        "sliding_mode"}
    assert all(v.params["vehicle"] == "sedan_d_oracle" for v in oracles.values())
    # Issue 18: and the EKF told each cell's true friction (identified vehicle), the bound of
    # the friction-adaptive filter.
    told = {k: v for k, v in s.estimator_variants.items() if v.cell_params}
    assert {k: (v.estimator, v.oracle, v.params, v.cell_params) for k, v in told.items()} == {
        "ekf_true_mu": ("ekf", True, {}, {"mu_nominal": "mu"})}


def test_good_file(tmp_path):
    s = load_study(write(tmp_path, GOOD))
    assert [c.name for c in s.cells] == ["v40_mu0.5", "v40_mu1"]
    assert s.estimators == ("kinematic", "ekf")
    assert s.estimator_params["ekf"] == {"mu_nominal": 0.8, "process_noise": (0.02, 0.05, 0.02)}
    assert s.cells[1].scenario.duration_s == 4.0
    assert s.seeds == [2000, 2001]


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ('estimators = ["kinematic", "ekf"]', 'estimators = ["kinematic", "ekff"]',
         "estimators[1]"),
        ("[estimator_params.ekf]", "[estimator_params.nope]", "estimator_params.nope"),
        ("mu_nominal = 0.8", "mu_nominall = 0.8", "estimator_params.ekf.mu_nominall"),
        ("mu = [0.5, 1.0]", "mu = [0.5, 2.0]", "grid.mu[1]"),
        ("mu = [0.5, 1.0]", "mu = [0.5, 1.0]\nspeed = 3", "grid.speed"),
        ('vehicle = "sedan_d"', 'vehicle = "sedan_d"\ncolour = "red"', "colour"),
        ("exclude_s = 1.0", "exclude_s = -1.0", "warmup.exclude_s"),
        ('manoeuvre = "jturn"', 'manoeuvre = "moose"', "grid.manoeuvre"),
    ],
)
def test_bad_files_name_the_key(tmp_path, old, new, key):
    assert old in GOOD
    with pytest.raises(ConfigError) as info:
        load_study(write(tmp_path, GOOD.replace(old, new)))
    msg = str(info.value)
    assert key in msg
    assert str(tmp_path) in msg  # and the file


def test_unknown_estimator_lists_the_known_ones(tmp_path):
    with pytest.raises(ConfigError, match="known estimators: .*ekf"):
        load_study(write(tmp_path, GOOD.replace('"ekf"]', '"lstmm"]')))


def test_listed_scenarios_and_their_errors(tmp_path):
    text = """
    name = "listed"
    [[scenario]]
    name = "a"
    manoeuvre = "jturn"
    direction = "left"
    speed_kmh = 40.0
    mu = 0.3
    steering_wheel_angle_deg = 60
    seed = 7
    [[scenario]]
    name = "b"
    manoeuvre = "dlc"
    direction = "left"
    speed_kmh = 50.0
    mu = 0.9
    """
    s = load_study(write(tmp_path, text))
    assert [c.name for c in s.cells] == ["a", "b"]
    assert s.cells[0].scenario.seed == 7
    with pytest.raises(ConfigError, match=r"scenario\[1\]\.mu"):
        load_study(write(tmp_path, text.replace("mu = 0.9", "mu = 0.0")))
    with pytest.raises(ConfigError, match="unique"):
        load_study(write(tmp_path, text.replace('name = "b"', 'name = "a"')))
    with pytest.raises(ConfigError, match="direction"):
        load_study(write(tmp_path, text.replace('direction = "left"\n    speed_kmh = 40.0',
                                                'direction = "left_right"\n    speed_kmh = 40.0')))


def test_unknown_study_name():
    with pytest.raises(ConfigError, match="known studies: .*reference"):
        load_study("nonexistent")


def test_missing_grid(tmp_path):
    with pytest.raises(ConfigError, match="grid"):
        load_study(write(tmp_path, 'name = "x"\n'))
