"""Parameter files: presets load, bad values give clear errors naming the field."""

from __future__ import annotations

import copy
import tomllib
from importlib import resources

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle.config import ConfigError, to_mapping
from vehicle.manoeuvres import Scenario
from vehicle.params import (
    VehicleParams,
    available_presets,
    load_vehicle,
    roll_gradient_rad_per_m_s2,
    vehicle_from_mapping,
)


def _preset_dict(name: str = "sedan_d") -> dict:
    path = resources.files("vehicle.data.presets") / f"{name}.toml"
    return tomllib.loads(path.read_text())


def test_presets_load_and_match_design_facts():
    assert {"sedan_d", "bmw_320i"} <= set(available_presets())
    p = load_vehicle("sedan_d")
    # DESIGN.md: 1530 kg (1370 sprung), a = 1.11 m, b = 1.67 m, track 1.55 m, h 0.54 m.
    assert (p.mass_kg, p.sprung_mass_kg) == (1530.0, 1370.0)
    assert p.wheelbase_m == pytest.approx(2.78)
    assert p.cog_height_m == 0.54 and p.track_front_m == 1.55
    assert p.tyre.fnomin_n == 4000.0 and p.tyre.pky1 == -14.95
    assert sum(p.static_axle_load_n) == pytest.approx(1530 * 9.81)
    # Roll gradient about 4 deg/g, as the preset's comment says.
    assert 3.0 < roll_gradient_rad_per_m_s2(p) * 9.81 * 57.3 < 5.5


def test_round_trip_through_mapping():
    p = load_vehicle("sedan_d")
    assert vehicle_from_mapping(to_mapping(p)) == p


def test_user_file(tmp_path):
    text = (resources.files("vehicle.data.presets") / "sedan_d.toml").read_text()
    f = tmp_path / "mine.toml"
    f.write_text(text.replace("mass_kg = 1530.0", "mass_kg = 1600.0"))
    assert load_vehicle(f).mass_kg == 1600.0
    assert load_vehicle(str(f)).mass_kg == 1600.0


def test_unknown_preset_lists_known():
    with pytest.raises(ConfigError, match="sedan_d"):
        load_vehicle("no_such_car")


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_vehicle(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("mass_kg = = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_vehicle(bad)


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (("mass_kg",), -1530.0, "mass_kg: expected >= 300.0 and <= 60000.0 \\[kg\\]"),
        (("sprung_mass_kg",), 2000.0, "sprung_mass_kg: expected < mass_kg"),
        (("tyre", "fnomin_n"), 0.0, "tyre.fnomin_n: expected > 0"),
        (("tyre", "pky1"), 14.95, "pky1: must have the sign of pdy1"),
        (("brakes", "front_fraction"), 1.5, "brakes.front_fraction: expected >= 0 and <= 1"),
        (("powertrain", "driven_axle"), "middle", "driven_axle: expected 'front' or 'rear'"),
        (("powertrain", "gear_ratios"), [3.5, 2.1], "upshift_speed_zero_throttle_kmh"),
        (("roll_centre_height_front_m",), 0.6, "roll_centre_height_front_m: expected below"),
        (("mass_kg",), "heavy", "mass_kg: expected a number"),
        (("steering_ratio",), float("nan"), "steering_ratio: expected >= 3.0 and <= 40.0"),
    ],
)
def test_bad_values_name_the_field(path, value, message):
    d = copy.deepcopy(_preset_dict())
    node = d
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(ConfigError, match=message):
        vehicle_from_mapping(d)


def test_missing_and_unknown_keys():
    d = _preset_dict()
    del d["tyre"]["pcy1"]
    with pytest.raises(ConfigError, match=r"tyre\.pcy1: missing required key"):
        vehicle_from_mapping(d)
    d = _preset_dict()
    d["wheel_base"] = 2.7
    with pytest.raises(ConfigError, match="wheel_base: unknown key in VehicleParams"):
        vehicle_from_mapping(d)


POSITIVE = [f.name for f in VehicleParams.__dataclass_fields__.values()
            if f.metadata.get("gt") == 0 and f.type in ("float", float)]


@settings(max_examples=40, deadline=None)
@given(field=st.sampled_from(POSITIVE), value=st.floats(max_value=0.0, allow_nan=False))
def test_non_positive_values_rejected(field, value):
    d = _preset_dict()
    d[field] = value
    with pytest.raises(ConfigError, match=field):
        vehicle_from_mapping(d)


@settings(max_examples=40, deadline=None)
@given(mu=st.one_of(st.floats(max_value=0.0), st.floats(min_value=1.5, exclude_min=True),
                    st.just(float("nan"))))
def test_scenario_rejects_bad_friction(mu):
    with pytest.raises(ConfigError, match="mu: expected 0 < mu <= 1.5"):
        Scenario(manoeuvre="jturn", speed_kmh=50, mu=mu)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"manoeuvre": "moose"}, "manoeuvre: expected one of"),  # slalom is a kind now
        ({"speed_kmh": -5}, "speed_kmh"),
        ({"direction": "up"}, "direction"),
        ({"direction": "left_right"}, "only applies to manoeuvre 'dlc'"),
        ({"seed": -1}, "seed"),
        ({"duration_s": 1.0}, "duration_s"),
    ],
)
def test_scenario_errors(kwargs, message):
    base = {"manoeuvre": "jturn", "speed_kmh": 50, "mu": 1.0}
    base.update(kwargs)
    with pytest.raises(ConfigError, match=message):
        Scenario(**base)


def test_a_plant_file_with_degrees_for_radians_is_refused_naming_the_slip():
    """Issue 21: max_steering_wheel_angle_rad = 515 (degrees) was accepted in the plant file."""
    data = tomllib.loads((resources.files("vehicle.data.presets") / "sedan_d.toml")
                         .read_text())
    data["max_steering_wheel_angle_rad"] = 515.0
    with pytest.raises(ConfigError, match=r"max_steering_wheel_angle_rad: .* got 515.0; likely "
                                          r"a unit slip \(/ 57.3: degrees for radians"):
        vehicle_from_mapping(data)
