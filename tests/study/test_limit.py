"""The limit of adhesion (issue 18): the limit study's file, cells with their own car and
faults, and the limit metrics (mu-hat where the tyres are highly utilised, the kinematic
envelope for every study, spins) against analytic values."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from estimators.base import Estimator
from study.config import available_studies, load_study
from study.metrics import (
    GRAVITY_M_S2,
    HIGH_UTILISATION,
    mu_summary,
    score,
    travel_sideslip_deg,
    tyre_utilisation,
)
from study.report import write_report
from study.runner import run_study
from study.tasks import EstimatorEntry
from vehicle.config import ConfigError
from vehicle.faults import DrivingVibration

#: A limit-like record pair: a J-turn whose friction drops from 1.0 to 0.3 mid-corner, and its
#: twin with the vibration fault (same seed), and a third on the rear-driven car.
STEP_AT_S = 4.0
LIMIT_LIKE = f"""
name = "limit_like"
vehicle = "sedan_d"
[warmup]
exclude_s = 1.0
[[scenario]]
name = "step"
manoeuvre = "jturn"
direction = "left"
speed_kmh = 50.0
mu = 1.0
steering_wheel_angle_deg = 60.0
duration_s = 6.0
seed = 7
road = {{ mu_step_to = 0.3, mu_step_at_s = {STEP_AT_S} }}
[[scenario]]
name = "step_vibration"
manoeuvre = "jturn"
direction = "left"
speed_kmh = 50.0
mu = 1.0
steering_wheel_angle_deg = 60.0
duration_s = 6.0
seed = 7
road = {{ mu_step_to = 0.3, mu_step_at_s = {STEP_AT_S} }}
faults = [{{ kind = "driving_vibration" }}]
[[scenario]]
name = "rwd"
manoeuvre = "jturn"
direction = "left"
speed_kmh = 50.0
mu = 0.5
steering_wheel_angle_deg = 60.0
duration_s = 4.0
seed = 8
vehicle = "sports_rwd"
"""


class FrictionStep(Estimator):
    """Test plug-in: vy = 0 and a friction estimate that steps from ``before`` to ``after``
    at ``step_at_s`` (the record's true friction when told the road), variance ``var``."""

    required_channels = ("vx",)
    outputs = ("vy", "mu", "mu_var")

    def __init__(self, before: float = 1.0, after: float = 0.3, step_at_s: float = STEP_AT_S,
                 var: float = 0.01) -> None:
        self.before, self.after, self.step_at_s, self.var = before, after, step_at_s, var

    def _step(self, t, dt, z):
        return (0.0, self.after if t >= self.step_at_s - 1e-9 else self.before, self.var)


@pytest.fixture(scope="module")
def limit_like(tmp_path_factory):
    root = tmp_path_factory.mktemp("limit_like")
    path = root / "limit_like.toml"
    path.write_text(textwrap.dedent(LIMIT_LIKE))
    study = load_study(path)
    entries = ["kinematic", "ekf",
               EstimatorEntry("mu_true", FrictionStep),
               EstimatorEntry("mu_const", FrictionStep, {"before": 0.5, "after": 0.5,
                                                         "var": 0.04})]
    result = run_study(study, root / "out", estimators=entries, workers=1)
    return study, result, root / "out"


def _value(result, estimator, cell, metric):
    m = result.metrics
    row = m[(m["estimator"] == estimator) & (m["cell"] == cell) & (m["metric"] == metric)]
    assert len(row) == 1, (estimator, cell, metric)
    return float(row["value"].iloc[0])


def test_the_limit_study_is_shipped_and_valid():
    assert "limit" in available_studies()
    study = load_study("limit")
    cells = {c.name: c for c in study.cells}
    assert {"dlc70_mu03", "dlc70_mu05", "dlc80_mu03", "dlc80_mu05", "mu_step_corner",
            "split_mu_braking", "sine_dwell80", "power_on_rwd", "dlc70_mu1_clean",
            "dlc70_mu1_vibration"} == set(cells)
    assert cells["power_on_rwd"].vehicle == "sports_rwd"
    assert study.cell_estimator_vehicle(cells["power_on_rwd"]) == "sports_rwd"
    assert study.cell_estimator_vehicle(cells["dlc70_mu03"]) == "sedan_d"
    assert cells["dlc70_mu1_vibration"].faults == (DrivingVibration(),)
    twin, clean = cells["dlc70_mu1_vibration"].scenario, cells["dlc70_mu1_clean"].scenario
    assert twin == clean  # the same record but for the fault
    assert cells["mu_step_corner"].scenario.road.mu_step_to == 0.3
    assert cells["split_mu_braking"].scenario.road.mu_right == 0.3
    # The reference's sliding cells, the same records (seeds) as the reference study's.
    ref = {c.name: c.scenario for c in load_study("reference").cells}
    assert cells["dlc70_mu03"].scenario == ref["v70_mu0.3"]
    assert cells["dlc70_mu05"].scenario == ref["v70_mu0.5"]


def test_a_cells_fault_table_is_validated_with_its_path(tmp_path):
    bad = LIMIT_LIKE.replace('faults = [{ kind = "driving_vibration" }]',
                             'faults = [{ kind = "driving_vibration", std = -1.0 }]')
    path = tmp_path / "bad.toml"
    path.write_text(textwrap.dedent(bad))
    with pytest.raises(ConfigError, match=r"scenario\[1\]\.faults\[0\]\.std: expected > 0 and "
                       r"<= 50 \[m/s\^2\], got -1\.0"):
        load_study(path)


def test_cells_with_their_own_car_and_faults(limit_like):
    _, result, _ = limit_like
    cells = result.cells.set_index("cell")
    assert cells.loc["rwd", "vehicle"] == "sports_rwd"
    assert cells.loc["step_vibration", "faults"] == "driving_vibration"
    # The rwd cell's estimators model the rwd car (its identified set), the others sedan_d.
    assert result.provenance["cell_estimator_vehicles"] == {"rwd": "sports_rwd"}
    assert result.provenance["estimators"]["ekf"]["params"]["vehicle"] == "sedan_d"


def test_the_vibration_twin_differs_from_its_clean_record_in_ay_only(limit_like):
    study, _, out = limit_like
    from study.cache import StudyCache
    from study.simulation import simulate_cached

    ds, _, simulated = simulate_cached(study, StudyCache(out / ".cache"))
    assert not simulated  # the study's run cached it
    s = ds.samples
    clean, twin = s[s["run_id"] == 0], s[s["run_id"] == 1]
    for col in s.columns:
        if col in ("run_id", "ay"):
            continue
        assert np.array_equal(clean[col].to_numpy(), twin[col].to_numpy()), col
    noise = twin["ay"].to_numpy() - clean["ay"].to_numpy()
    # 1,201 samples of the fault's noise: its std within 5 standard errors (heavy tails: 3x a
    # normal's), its peak at most the clip.
    assert np.std(noise) == pytest.approx(3.91, rel=5 * 3 / math.sqrt(2 * noise.size))
    assert np.abs(noise).max() <= 15.0


def test_mu_scores_zero_when_true_and_the_analytic_error_when_constant(limit_like):
    _, result, _ = limit_like
    truth = result.truth[result.truth["cell"] == "step"]
    t = truth["t"].to_numpy()
    scored = (t - t[0] >= 1.0 - 1e-9) & (np.abs(truth["speed"].to_numpy()) >= 5 / 3.6)
    high = scored & (truth["utilisation"].to_numpy() > HIGH_UTILISATION)
    n_high = int(high.sum())
    assert n_high > 50  # the record is at the limit after the step
    assert _value(result, "mu_true", "step", "n_high_util") == n_high
    assert _value(result, "mu_true", "step", "mu_rmse_high_util") == pytest.approx(0, abs=1e-12)
    assert _value(result, "mu_true", "step", "mu_nees_high_util") == pytest.approx(0, abs=1e-12)
    # A constant 0.5: error 0.5 on the dry part (mu 1) and 0.2 on the wet, RMS over the
    # highly utilised samples of each.
    mu_true = truth["mu"].to_numpy()[high]
    assert set(np.round(mu_true, 9)) <= {1.0, 0.3}
    expected = math.sqrt(np.mean((mu_true - 0.5) ** 2))
    assert _value(result, "mu_const", "step", "mu_rmse_high_util") == pytest.approx(
        expected, rel=1e-12)
    assert _value(result, "mu_const", "step", "mu_nees_high_util") == pytest.approx(
        expected**2 / 0.04, rel=1e-12)
    # Estimators without mu get no mu rows.
    m = result.metrics
    assert m[(m["estimator"] == "ekf") & m["metric"].str.startswith("mu_")].empty


def test_envelope_nees_and_spin_rows_for_every_estimator(limit_like):
    _, result, out = limit_like
    m = result.metrics
    for name in ("kinematic", "ekf", "mu_true"):
        for cell in ("step", "step_vibration", "rwd"):
            assert _value(result, name, cell, "unreasonable_samples") >= 0
            assert _value(result, name, cell, "true_spin") == 0.0
    assert not m[(m["estimator"] == "ekf") & (m["metric"] == "nees_mean")].empty
    # vy = 0 throughout is always inside the envelope.
    assert _value(result, "mu_true", "step", "unreasonable_samples") == 0.0
    write_report(result, out, workers=1)
    report = (out / "appendix.md").read_text()  # per-record detail: the report's appendix
    assert "## At the limit of adhesion" in report
    assert "### Samples outside the kinematic envelope" in report
    assert "### μ̂ where the tyre utilisation > 0.7" in report
    assert "limit_step.png" in report
    from PIL import Image

    with Image.open(out / "figures" / "limit_step.png") as im:
        assert im.size[0] <= 1600


def test_tyre_utilisation_of_a_steady_circle():
    # vx constant on a circle of radius R: ay = vx^2 / R, ax = 0.
    t = np.arange(0, 5, 0.005)
    vx, radius, mu = 15.0, 50.0, 0.6
    u = tyre_utilisation(t, np.full(t.size, vx), np.full(t.size, 0.3),
                         np.full(t.size, vx / radius), np.full(t.size, mu))
    ay, ax = vx**2 / radius, -vx / radius * 0.3  # ax = dvx/dt - r vy
    assert np.allclose(u, math.hypot(ax, ay) / (mu * GRAVITY_M_S2), rtol=1e-12)
    # Two records in one table: no difference across the clock's restart.
    tt = np.concatenate([t, t])
    vy = np.concatenate([np.full(t.size, 0.0), np.full(t.size, 5.0)])
    u2 = tyre_utilisation(tt, np.full(tt.size, vx), vy, np.zeros(tt.size), np.full(tt.size, mu))
    assert np.allclose(u2, 0.0)


def test_spin_flag_and_events():
    assert np.allclose(travel_sideslip_deg(np.radians([10, -40, 170, -175, 90])),
                       [10, 40, 10, 5, 90])
    t = np.arange(0, 3, 0.005)
    vy = np.zeros(t.size)
    side = np.where(t > 2, math.radians(35), 0.0)
    out = score(t, vy, side, vy, np.full(t.size, 10.0),
                events=[(2.1, "spin detected"), (2.2, "re-initialised"), (2.3, "SPIN again")])
    assert out["true_spin"] == 1.0 and out["spin_events"] == 2.0
    reversing = score(t, vy, np.full(t.size, math.pi), vy, np.full(t.size, -2.0))
    assert reversing["true_spin"] == 0.0 and "spin_events" not in reversing


def test_mu_summary_without_high_samples_and_with_nan():
    low = mu_summary(np.full(10, 0.5), np.full(10, 0.4), None, np.full(10, 0.2))
    assert low["n_high_util"] == 0 and math.isnan(low["mu_rmse_high_util"])
    part = mu_summary(np.full(4, 0.5), np.array([0.4, np.nan, 0.6, 0.5]), np.full(4, 0.01),
                      np.array([0.9, 0.9, 0.9, 0.1]))
    assert part["n_high_util"] == 2
    assert part["mu_rmse_high_util"] == pytest.approx(0.1)
    assert part["mu_nees_high_util"] == pytest.approx(1.0)


def test_the_true_mu_oracle_on_a_step_and_a_car_of_its_own(limit_like, tmp_path):
    """Cell values and cell cars together: each cell's entry has its car and its friction; the
    friction step's cells get the friction before the step, and the report says so."""
    from study.report import ORACLE_MARK, truth_note
    from study.runner import _cell_entries, study_estimators

    study, _, out = limit_like
    path = tmp_path / "limit_like.toml"
    path.write_text(textwrap.dedent(LIMIT_LIKE) + textwrap.dedent("""
        [estimator_variants.ekf_true_mu]
        estimator = "ekf"
        oracle = true
        params = { mu_nominal = "cell.mu" }
        """))
    told = load_study(path)
    names = ["ekf", "ekf_true_mu"]
    per_cell, own, values = _cell_entries(told, names, study_estimators(told, names)[0])
    assert own == {"rwd": "sports_rwd"}
    assert values == {"ekf_true_mu": {"step": {"mu_nominal": 1.0},
                                      "step_vibration": {"mu_nominal": 1.0},
                                      "rwd": {"mu_nominal": 0.5}}}
    rwd = {e.name: e for e in per_cell["rwd"]}
    assert rwd["ekf_true_mu"].params["vehicle"] == rwd["ekf"].params["vehicle"] == "sports_rwd"
    assert rwd["ekf_true_mu"].params["mu_nominal"] == 0.5 and rwd["ekf_true_mu"].oracle
    result = run_study(told, tmp_path / "out", estimators=names, workers=1,
                       cache_dir=out / ".cache")
    assert len(result.failures) == 0 and result.stats["simulated"] is False
    note = truth_note(result)
    assert "(step, step_vibration): the variant is given the friction before the step" in note
    text = write_report(result, tmp_path / "out", workers=1).read_text()
    assert note in text and f"ekf_true_mu {ORACLE_MARK}" in text
