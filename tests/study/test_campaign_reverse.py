"""The ``reverse`` manoeuvre in campaigns: parking-speed draws that leave the record's other
draws where they were, and the shipped campaigns that ask for it."""

from __future__ import annotations

from importlib import resources

import numpy as np

from study.campaign import CampaignSpec, draw_records, load_campaign
from study.campaign_draw import DEFAULT_MANOEUVRES, REVERSE_SPEED_KMH, REVERSE_STEER_SCALE
from vehicle.manoeuvres import KINDS


def test_reverse_draws_parking_speeds_and_keeps_the_other_draws():
    kw = dict(n_records=300, seed=5, speed_kmh_min=30.0, speed_kmh_max=100.0, p_fault=0.5)
    rev = draw_records(CampaignSpec(manoeuvres=("reverse",), **kw))
    jt = draw_records(CampaignSpec(manoeuvres=("jturn",), **kw))
    speed = np.array([r.scenario.speed_kmh for r in rev])
    lo, hi = REVERSE_SPEED_KMH
    assert speed.min() >= lo and speed.max() <= hi
    # The speed's place in the range is the drawn one: uniform over [lo, hi] as the jturn's
    # over [30, 100] (the same draw, rescaled).
    u_rev = (speed - lo) / (hi - lo)
    u_jt = (np.array([r.scenario.speed_kmh for r in jt]) - 30.0) / 70.0
    np.testing.assert_allclose(u_rev, u_jt, rtol=0, atol=1e-12)
    angle = np.array([r.scenario.steering_wheel_angle_deg for r in rev])
    np.testing.assert_allclose(
        angle, REVERSE_STEER_SCALE * np.array([r.scenario.steering_wheel_angle_deg for r in jt]))
    assert angle.min() >= 60.0 and angle.max() <= 360.0
    # Friction, direction, road, seed, vehicle and fault: the same draws as any other kind.
    for a, b in zip(rev, jt, strict=True):
        assert (a.scenario.mu, a.scenario.direction, a.scenario.road, a.scenario.seed) == (
            b.scenario.mu, b.scenario.direction, b.scenario.road, b.scenario.seed)
        assert (a.vehicle, a.variant, a.fault) == (b.vehicle, b.variant, b.fault)


def test_shipped_campaigns_draw_reverse_and_robustness_covers_every_manoeuvre():
    root = resources.files("study.studies")
    robust = load_campaign(root / "robustness.toml")
    assert set(robust.spec.manoeuvres) == set(KINDS)
    recs = draw_records(robust.spec)
    assert {r.scenario.manoeuvre for r in recs} == set(KINDS)
    assert "reverse" in load_campaign(root / "montecarlo.toml").spec.manoeuvres
    assert "reverse" not in DEFAULT_MANOEUVRES  # its speed is not the campaign's range
