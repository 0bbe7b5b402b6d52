"""The estimators' own vehicle parameters (estimators.params)."""

from __future__ import annotations

import math
import re
import tomllib
from importlib import resources

import pytest
from hypothesis import given
from hypothesis import strategies as st

from estimators.params import (
    SingleTrackParams,
    available_single_track,
    load_single_track,
    single_track_from_mapping,
    single_track_to_toml,
)
from vehicle.config import ConfigError

MINIMAL = """\
mass_kg = 1200.0
yaw_inertia_kgm2 = 1800.0
cog_to_front_axle_m = 1.0
cog_to_rear_axle_m = 1.5
steering_ratio = 15.0
cornering_stiffness_front_n_rad = 70000.0
cornering_stiffness_rear_n_rad = 120000.0
"""


def test_ten_line_file_loads_with_defaults(tmp_path):
    path = tmp_path / "car.toml"
    path.write_text(MINIMAL)
    p = load_single_track(path)
    assert p.cornering_stiffness_rear_n_rad == 120000.0
    assert p.peak_friction == 1.0
    # Static loads from the CoG position: they sum to m g, front share b / L.
    fz_f, fz_r = p.static_axle_load_n
    assert fz_f + fz_r == pytest.approx(1200.0 * 9.80665)
    assert fz_f / (fz_f + fz_r) == pytest.approx(1.5 / 2.5)


def test_understeer_gradient_sign():
    p = load_single_track("sedan_d_oracle")
    # Analytic: K = m (b Cr - a Cf) / (L Cf Cr).
    a, b = p.cog_to_front_axle_m, p.cog_to_rear_axle_m
    cf, cr = p.cornering_stiffness_front_n_rad, p.cornering_stiffness_rear_n_rad
    k = p.mass_kg * (b * cr - a * cf) / ((a + b) * cf * cr)
    assert p.understeer_gradient_rad_s2_m == pytest.approx(k)
    assert k > 0  # the sedan understeers
    stiff_rear = p.with_(cornering_stiffness_rear_n_rad=3 * cf)
    assert stiff_rear.understeer_gradient_rad_s2_m > k


def test_round_trip(tmp_path):
    p = load_single_track("sedan_d_oracle")
    path = tmp_path / "p.toml"
    path.write_text(single_track_to_toml(p, header="round trip"))
    assert load_single_track(path) == p


def test_shipped_oracle_equals_derivation():
    from study.oracle import oracle_single_track

    assert load_single_track("sedan_d_oracle") == oracle_single_track("sedan_d")
    assert "sedan_d_oracle" in available_single_track()


def test_plant_file_refused_with_hint():
    from importlib import resources

    plant = resources.files("vehicle.data.presets") / "sedan_d.toml"
    with pytest.raises(ConfigError, match="truth-plant vehicle file"):
        load_single_track(str(plant))


def test_unknown_name_lists_shipped():
    with pytest.raises(ConfigError, match="sedan_d_oracle"):
        load_single_track("no_such_car")


@given(value=st.one_of(st.floats(max_value=0.0), st.just(math.nan), st.just(math.inf)))
def test_out_of_range_names_field(value, tmp_path_factory):
    path = tmp_path_factory.mktemp("p") / "car.toml"
    text = MINIMAL.replace("mass_kg = 1200.0", f"mass_kg = {value!r}")
    path.write_text(text)
    with pytest.raises(ConfigError, match="mass_kg"):
        load_single_track(path)


def test_implausible_stiffness_ratio_refused():
    p = load_single_track("sedan_d_oracle")
    with pytest.raises(ConfigError, match="cornering_stiffness_rear_n_rad"):
        p.with_(cornering_stiffness_rear_n_rad=p.cornering_stiffness_front_n_rad * 50)


def test_params_are_frozen():
    p = load_single_track("sedan_d_oracle")
    assert isinstance(p, SingleTrackParams)
    with pytest.raises(AttributeError):
        p.mass_kg = 1.0  # type: ignore[misc]


# --- plausibility (issue 21: unit slips were accepted and ran silently wrong) ---------------
@pytest.mark.parametrize(("key", "value", "slip"), [
    ("cornering_stiffness_front_n_rad", 98.9, "x 1000"),  # kN/rad for N/rad
    ("max_steering_wheel_angle_rad", 515.0, "/ 57.3"),  # degrees for radians
    ("cog_to_front_axle_m", 1110.0, "/ 1000"),  # mm for m
    ("mass_kg", 1.53, "x 1000"),  # t for kg
])
def test_an_implausible_value_is_refused_naming_the_likely_unit_slip(key, value, slip):
    data = tomllib.loads((resources.files("estimators.data.vehicles") / "sedan_d.toml")
                         .read_text())
    data[key] = value
    with pytest.raises(ConfigError, match=rf"^{key}: expected .* got {value!r}; likely a unit "
                                          rf"slip \({re.escape(slip)}"):
        single_track_from_mapping(data)


def test_every_shipped_vehicle_file_is_plausible():
    for name in available_single_track():
        load_single_track(name)
