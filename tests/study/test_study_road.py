"""A road per cell in study files (issue 10 item 3): parsed as vehicle.road.Road (the type the
campaign draws), errors naming the key, in the dataset's cache key, and physics in the data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from study import cache as cache_mod
from study.config import load_study, study_from_mapping
from vehicle.config import ConfigError
from vehicle.params import GRAVITY_M_S2, load_vehicle
from vehicle.plant import Plant
from vehicle.road import Road
from vehicle.sensors import load_sensor_spec
from vehicle.simulate import DEFAULT_DT_S, simulate


def _study(road=None, grid=False):
    cell = {"manoeuvre": "jturn", "direction": "left", "speed_kmh": 60.0, "mu": 1.0}
    if grid:
        g = {"manoeuvre": "jturn", "direction": "left", "speeds_kmh": [60.0], "mu": [1.0]}
        if road is not None:
            g["road"] = road
        return study_from_mapping({"name": "t", "grid": g}, source="t.toml")
    if road is not None:
        cell["road"] = road
    return study_from_mapping({"name": "t", "scenario": [cell]}, source="t.toml")


def test_road_tables_in_scenarios_and_grids_become_roads():
    assert _study().cells[0].scenario.road == Road()
    sc = _study({"bank_deg": 3.0, "grade_deg": -2.0}).cells[0].scenario
    assert sc.road == Road(bank_deg=3.0, grade_deg=-2.0)
    step = {"mu_step_to": 0.3, "mu_step_at_s": 5.0}
    assert _study(step, grid=True).cells[0].scenario.road == Road(**step)
    assert _study({"mu_right": 0.2}).cells[0].scenario.road.mu_right == 0.2


@pytest.mark.parametrize("road, message", [
    ({"bank_deg": 20.0}, r"t\.toml: scenario\[0\]\.road\.bank_deg: expected >= -15 and <= 15 "
                         r"\[deg\], got 20\.0"),
    ({"grade_deg": "steep"}, r"scenario\[0\]\.road\.grade_deg: expected a number .*\[deg\], "
                             r"got 'steep'"),
    ({"camber_deg": 1.0}, r"scenario\[0\]\.road\.camber_deg: unknown key in Road; known keys"),
    ({"mu_step_to": 0.3}, r"scenario\[0\]\.road\.mu_step_to: needs exactly one of "
                          r"mu_step_at_m, mu_step_at_s"),
    ({"mu_right": 0.0}, r"scenario\[0\]\.road\.mu_right: expected > 0 and <= 1\.5 \[1\], "
                        r"got 0\.0"),
    ("flat", r"scenario\[0\]\.road: expected a table, got 'flat'"),
])
def test_bad_roads_are_named_with_unit_and_value(road, message):
    with pytest.raises(ConfigError, match=message):
        _study(road)


def test_grid_road_errors_name_the_grid():
    with pytest.raises(ConfigError, match=r"grid\.road\.bank_deg: expected >= -15"):
        _study({"bank_deg": -16.0}, grid=True)


def test_the_road_is_part_of_the_dataset_cache_key():
    vp, spec = load_vehicle("sedan_d"), load_sensor_spec("default")

    def key(road):
        return cache_mod.dataset_key(_study(road).scenarios, vp, spec, DEFAULT_DT_S)

    flat = key(None)
    assert key({"bank_deg": 0.0}) == flat  # the default road is the default road
    keys = {key(r) for r in ({"bank_deg": 3.0}, {"bank_deg": 3.5}, {"grade_deg": 3.0},
                             {"mu_right": 0.5}, {"mu_step_to": 0.5, "mu_step_at_s": 4.0},
                             {"mu_step_to": 0.5, "mu_step_at_m": 40.0})}
    assert len(keys) == 6 and flat not in keys


@pytest.mark.slow
def test_a_banked_cell_reads_the_banks_gravity_in_ay(tmp_path):
    """Two cells of a study file, standing still on the brake (the run-in of a reversing
    record, whose driver holds the car firmly until it moves off at 2 s), one on the flat and
    one on a 3 deg bank. The body IMU
    of the banked car reads g sin(bank + phi) more lateral acceleration, phi the body's roll
    on its springs, K phi = m_s h (g cos(bank) sin(phi) + g sin(bank)). Same seed, so the same
    noise and offset: the difference of the two ay channels' means over the last second is
    that, within the channel's resolution (each sample is rounded to it), once the body has
    settled on its springs (from 1.2 s)."""
    path = tmp_path / "bank.toml"
    cell = ('manoeuvre = "reverse"\ndirection = "left"\nspeed_kmh = 5\nmu = 1.0\n'
            "duration_s = 2.5\nseed = 11\n")
    path.write_text('name = "bank"\n[[scenario]]\nname = "flat"\n' + cell
                    + '[[scenario]]\nname = "bank3"\n' + cell + "road = { bank_deg = 3.0 }\n")
    study = load_study(path)
    assert [c.name for c in study.cells] == ["flat", "bank3"]
    vp = load_vehicle(study.vehicle)
    spec = load_sensor_spec(study.sensors)
    ds = simulate(study.scenarios, vehicle=vp, sensors=spec, workers=1)
    assert ds.runs["road_bank_deg"].tolist() == [0.0, 3.0]
    s = ds.samples
    last = (s["t"] >= 1.2) & (s["t"] < 2.0)
    ay = [s.loc[last & (s["run_id"] == i), "ay"].mean() for i in (0, 1)]
    assert (s.loc[last & (s["run_id"] == 1), "true_vx"] == 0.0).all()
    plant = Plant(vp)
    bank, g = math.radians(3.0), GRAVITY_M_S2
    ms, h, k = vp.sprung_mass_kg, plant.h_roll_arm, plant.k_roll.sum()
    phi = 0.0
    for _ in range(50):  # the roll equilibrium's fixed point
        phi = ms * h * g * (math.cos(bank) * math.sin(phi) + math.sin(bank)) / k
    expected = g * math.sin(bank + phi)
    assert expected > g * math.sin(bank) > 0.5  # the bank alone: 0.51 m/s^2
    assert ay[1] - ay[0] == pytest.approx(expected, abs=spec.channel("ay").resolution)
    assert np.isfinite(ay).all()
