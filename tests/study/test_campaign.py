"""Monte Carlo campaigns (study.campaign): seeded draws, the envelope, a tiny end-to-end run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from study.campaign import (
    CampaignSpec,
    draw_records,
    fault_classes,
    load_campaign,
    variant_perturbations,
)
from study.campaign_chunks import unreasonable_fraction
from vehicle.config import ConfigError


def test_record_i_does_not_depend_on_the_campaign_size():
    small = draw_records(CampaignSpec(n_records=5, seed=3))
    large = draw_records(CampaignSpec(n_records=50, seed=3))
    assert small == large[:5]
    assert draw_records(CampaignSpec(n_records=5, seed=4)) != small


def test_draw_statistics_follow_the_spec():
    spec = CampaignSpec(n_records=2000, seed=1, vehicles=("sedan_d", "suv"), p_fault=0.3,
                        p_split_mu=0.2, p_mu_step=0.0, speed_kmh_min=40.0,
                        speed_kmh_max=60.0, bank_deg_max=2.0)
    recs = draw_records(spec)
    n = len(recs)
    # Binomial tolerances: 4 standard deviations.
    fault_rate = np.mean([r.fault != "" for r in recs])
    assert abs(fault_rate - 0.3) < 4 * math.sqrt(0.3 * 0.7 / n)
    split = np.mean([r.scenario.road.mu_right is not None for r in recs])
    assert abs(split - 0.2) < 4 * math.sqrt(0.2 * 0.8 / n)
    assert all(r.scenario.road.mu_step_to is None for r in recs)
    speeds = np.array([r.scenario.speed_kmh for r in recs])
    assert speeds.min() >= 40.0 and speeds.max() <= 60.0
    assert abs(speeds.mean() - 50.0) < 4 * (20 / math.sqrt(12)) / math.sqrt(n)
    banks = np.array([r.scenario.road.bank_deg for r in recs])
    assert np.abs(banks).max() <= 2.0
    assert {r.vehicle for r in recs} == {"sedan_d", "suv"}
    # every fault class is drawn, about equally often
    classes = fault_classes("faulty")
    counts = {k: sum(r.fault == k for r in recs) for k in classes}
    assert min(counts.values()) > 0
    assert set(r.scenario.seed for r in recs).__len__() == n  # one seed per record


def test_variant_zero_is_the_nominal_car():
    spec = CampaignSpec(variants_per_vehicle=3, seed=2)
    perts = variant_perturbations(spec, "sedan_d")
    assert perts[0].is_nominal and not perts[1].is_nominal and len(perts) == 3
    assert variant_perturbations(spec, "sedan_d") == perts
    assert variant_perturbations(spec, "suv") != perts


def test_envelope():
    n, dt = 400, 0.005
    vx = np.full(n, 20.0)
    # Straight running, no lateral excitation: 0.3 m/s is possible, 0.8 is not.
    zeros = np.zeros(n)
    assert unreasonable_fraction(np.full(n, 0.3), vx, zeros, zeros, dt) == 0.0
    assert unreasonable_fraction(np.full(n, 0.8), vx, zeros, zeros, dt) == 1.0
    # A steady sideslip needs an excitation history: |ay - r vx| of 2 m/s^2 for 1 s builds
    # up to 2 m/s of budget, below the geometric bound tan(20 deg) 20 = 7.3 m/s.
    ay = np.where(np.arange(n) < 200, 2.0, 0.0)
    vy = np.clip(np.arange(n) * dt * 2.0, 0, 2.0)
    assert unreasonable_fraction(vy, vx, ay, zeros, dt) == 0.0
    assert unreasonable_fraction(vy + 1.0, vx, ay, zeros, dt) > 0.4
    # At rest the geometric bound is the floor; NaN estimates are unreasonable.
    assert unreasonable_fraction(np.full(n, np.nan), zeros, zeros, zeros, dt) == 1.0


def test_spec_validation_names_the_field(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[campaign]\nn_records = 10\nspeed_kmh_min = 90.0\nspeed_kmh_max = 50.0\n")
    with pytest.raises(ConfigError, match="speed_kmh_min"):
        load_campaign(path)
    path.write_text("[campaign]\nmanoeuvres = ['moonwalk']\n")
    with pytest.raises(ConfigError, match="manoeuvres"):
        load_campaign(path)
    path.write_text("[campaign]\nn_records = -1\n")
    with pytest.raises(ConfigError, match="n_records"):
        load_campaign(path)


def test_shipped_montecarlo_campaign_loads():
    from importlib import resources

    c = load_campaign(resources.files("study.studies") / "montecarlo.toml")
    assert c.spec.n_records == 1000 and len(c.spec.vehicles) >= 5


def test_tiny_campaign_end_to_end(tmp_path):
    from study.campaign import Campaign, run_campaign

    spec = CampaignSpec(n_records=3, seed=5, vehicles=("sedan_d",), manoeuvres=("jturn",),
                        variants_per_vehicle=2, p_fault=1.0, speed_kmh_min=40,
                        speed_kmh_max=60)
    camp = Campaign(name="tiny", description="test", spec=spec, estimators=None)
    out = tmp_path / "out"
    res = run_campaign(camp, out, estimators=["kinematic", "luenberger"], workers=1)
    assert res.stats["simulated"] == 3
    assert set(res.metrics["estimator"]) == {"kinematic", "luenberger"}
    assert len(res.records) == 3 and (res.records["fault"] != "none").all()
    text = (out / "report.md").read_text()
    for section in ("Error distribution", "Failure rate per fault class", "Worst records",
                    "Provenance"):
        assert section in text
    # Resumes from the cache: nothing simulated again, same numbers.
    again = run_campaign(camp, out, estimators=["kinematic", "luenberger"], workers=1)
    assert again.stats["simulated"] == 0
    def accuracy(m):  # the compute cost (us_per_step) is timed anew on every run
        m = m[m["metric"] != "us_per_step"]
        return m.sort_values(["estimator", "cell", "metric"])["value"].to_numpy()

    a, b = accuracy(res.metrics), accuracy(again.metrics)
    assert a.size >= 2 * 3 * 5
    np.testing.assert_array_equal(a, b)


def test_cover_design_covers_every_class_once():
    from importlib import resources

    from study.campaign import ROAD_FEATURES

    camp = load_campaign(resources.files("study.studies") / "robustness.toml")
    recs = draw_records(camp.spec)
    spec = camp.spec
    assert {r.vehicle for r in recs} == set(spec.vehicles)
    assert {r.scenario.manoeuvre for r in recs} == set(spec.manoeuvres)
    assert {r.fault for r in recs} == {"", *fault_classes(spec.faults_from)}
    roads = [r.scenario.road for r in recs]
    seen = {"flat" if rd.is_default else "bank" if rd.bank_deg else "grade" if rd.grade_deg
            else "split_mu" if rd.mu_right is not None else "mu_step" for rd in roads}
    assert seen == set(ROAD_FEATURES)
    # a bank large enough to matter: >= 1.75 deg adds >= 0.3 m/s^2 to the measured ay
    assert max(abs(rd.bank_deg) for rd in roads) >= 1.75


def test_a_friction_step_happens_within_its_record():
    """Steps are drawn at 4-10 s; a sine with dwell lasts 6.9 s. A step at or after the end
    never happens: such records said "friction step" (6 of the Monte Carlo campaign's 1,000,
    4 of fleet_train's 360). Drawn freely the record now carries no step; forced by the cover
    design the step moves into the record."""
    spec = CampaignSpec(n_records=300, seed=2, manoeuvres=("sine_dwell", "sine", "jturn"),
                        p_mu_step=1.0, p_split_mu=0.0)
    recs = draw_records(spec)
    steps = [r.scenario for r in recs if r.scenario.road.mu_step_to is not None]
    assert len(steps) > 100  # the jturn's 12 s hold every step
    assert all(sc.road.mu_step_at_s < sc.record_duration_s for sc in steps)
    assert any(r.scenario.manoeuvre == "sine_dwell" and r.scenario.road.mu_step_to is None
               for r in recs)
    cover = CampaignSpec(n_records=40, seed=2, design="cover", manoeuvres=("sine_dwell",),
                         p_fault=0.0)
    forced = [r.scenario for r in draw_records(cover)
              if r.scenario.road.mu_step_to is not None]
    assert forced and all(sc.road.mu_step_at_s < sc.record_duration_s for sc in forced)


def test_cover_design_refuses_too_few_records():
    spec = CampaignSpec(n_records=3, design="cover", vehicles=("sedan_d", "suv"))
    with pytest.raises(ConfigError, match="n_records"):
        draw_records(spec)


def test_a_report_names_the_campaign_file_as_it_holds_on_another_machine(tmp_path):
    """A shipped campaign by its place in the package, another file by the path it was given,
    each with its bytes' hash (the absolute path of this checkout meant nothing elsewhere)."""
    from importlib import resources

    from study.atomic import file_sha256
    from study.campaign import campaign_label

    shipped = resources.files("study.studies") / "robustness.toml"
    assert campaign_label(shipped) == (f"study/studies/robustness.toml "
                                       f"(sha256 {file_sha256(shipped)})")
    mine = tmp_path / "mine.toml"
    mine.write_text("[campaign]\nn_records = 2\n")
    assert campaign_label(mine) == f"{mine} (sha256 {file_sha256(mine)})"
    assert campaign_label("") == ""
