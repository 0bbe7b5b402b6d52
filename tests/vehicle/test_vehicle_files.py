"""Vehicle files a user writes: ``base =`` inheritance with overrides, per-axle tyres."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vehicle.config import ConfigError, to_mapping
from vehicle.params import load_vehicle, merge_tables, vehicle_from_mapping
from vehicle.plant import Plant
from vehicle.tyre import cornering_stiffness, tyre_forces

SEDAN = load_vehicle("sedan_d")


def _write(path, text: str):
    path.write_text(text)
    return path


def test_base_with_overrides_changes_only_those_fields(tmp_path):
    f = _write(tmp_path / "heavy.toml", 'base = "sedan_d"\nmass_kg = 1700.0\n'
               "[brakes]\nfront_fraction = 0.65\n")
    p = load_vehicle(f)
    assert p.mass_kg == 1700.0 and p.brakes.front_fraction == 0.65
    # The rest of the [brakes] table is the base's (merged key by key, not replaced).
    assert p.brakes.max_brake_torque_nm == SEDAN.brakes.max_brake_torque_nm
    assert p.name == "heavy"  # named after its file unless it says otherwise
    expect = dataclasses.replace(SEDAN, name="heavy", mass_kg=1700.0,
                                 brakes=dataclasses.replace(SEDAN.brakes, front_fraction=0.65))
    assert p == expect


def test_base_path_is_relative_to_the_file_and_chains(tmp_path):
    (tmp_path / "cars").mkdir()
    _write(tmp_path / "cars" / "a.toml", 'base = "sedan_d"\nname = "a"\nmass_kg = 1600.0\n')
    f = _write(tmp_path / "cars" / "b.toml", 'base = "a.toml"\nyaw_inertia_kgm2 = 2400.0\n')
    p = load_vehicle(f)
    assert (p.name, p.mass_kg, p.yaw_inertia_kgm2) == ("b", 1600.0, 2400.0)


def test_base_errors_name_the_file_and_field(tmp_path):
    f = _write(tmp_path / "x.toml", 'base = "no_such_car"\n')
    with pytest.raises(ConfigError, match="base = 'no_such_car'.*known presets"):
        load_vehicle(f)
    _write(tmp_path / "p.toml", 'base = "q.toml"\n')
    _write(tmp_path / "q.toml", 'base = "p.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load_vehicle(tmp_path / "p.toml")
    f = _write(tmp_path / "bad.toml", 'base = "sedan_d"\n[tyre]\nfnomin_n = -1.0\n')
    with pytest.raises(ConfigError, match=r"bad.toml: tyre\.fnomin_n: expected > 0"):
        load_vehicle(f)
    f = _write(tmp_path / "bad2.toml", 'base = "sedan_d"\n[tyre_rear]\npky1 = 3.0\n')
    with pytest.raises(ConfigError, match=r"tyre_rear\.pky1: must have the sign of pdy1"):
        load_vehicle(f)
    f = _write(tmp_path / "bad3.toml", 'base = "sedan_d"\n[powertrain]\nfinal_drive = 3\n')
    with pytest.raises(ConfigError, match=r"powertrain\.final_drive: unknown key"):
        load_vehicle(f)
    f = _write(tmp_path / "bad4.toml", "base = 3\n")
    with pytest.raises(ConfigError, match="base: expected a preset name"):
        load_vehicle(f)


def test_merge_tables_replaces_lists_and_merges_tables():
    base = {"a": 1, "t": {"x": 1, "y": 2}, "l": [1, 2]}
    out = merge_tables(base, {"t": {"y": 3}, "l": [5]})
    assert out == {"a": 1, "t": {"x": 1, "y": 3}, "l": [5]}
    assert base["t"] == {"x": 1, "y": 2}  # inputs untouched


def test_one_tyre_table_means_the_same_tyre_on_both_axles():
    assert SEDAN.tyre_front == SEDAN.tyre_rear == SEDAN.tyre
    d = to_mapping(SEDAN)  # written out per axle, read back the same
    assert set(d) >= {"tyre_front", "tyre_rear"} and "tyre" not in d
    assert vehicle_from_mapping(d) == SEDAN


def test_staggered_tyres(tmp_path):
    # A stiffer rear axle: PKY1 40 % larger in magnitude on the rear tyre only.
    f = _write(tmp_path / "stag.toml",
               f'base = "sedan_d"\n[tyre_rear]\npky1 = {SEDAN.tyre_rear.pky1 * 1.4}\n')
    p = load_vehicle(f)
    assert p.tyre_front == SEDAN.tyre_front
    assert p.tyre_rear == dataclasses.replace(SEDAN.tyre_rear, pky1=SEDAN.tyre_rear.pky1 * 1.4)
    assert not p.same_tyre_on_both_axles
    with pytest.raises(ConfigError, match="different tyres; use tyre_front and tyre_rear"):
        _ = p.tyre
    k_f = cornering_stiffness(4000.0, p.tyre_front)
    k_r = cornering_stiffness(4000.0, p.tyre_rear)
    assert k_r / k_f == pytest.approx(1.4, rel=1e-12)


def test_plant_uses_each_axles_tyre(tmp_path):
    f = _write(tmp_path / "stag.toml",
               'base = "sedan_d"\n[tyre_rear]\npky1 = -20.0\npdy1 = -1.1\n')
    p = load_vehicle(f)
    plant = Plant(p)
    rng = np.random.default_rng(0)
    kappa = rng.uniform(-0.05, 0.05, (5, 4))
    alpha = rng.uniform(-0.1, 0.1, (5, 4))
    fz = rng.uniform(2000, 6000, (5, 4))
    fx, fy = plant.tyre_forces(kappa, alpha, fz, 0.8)
    for cols, tyre in ((slice(0, 2), p.tyre_front), (slice(2, 4), p.tyre_rear)):
        ex, ey = tyre_forces(kappa[:, cols], alpha[:, cols], fz[:, cols], 0.8, tyre,
                             plant.side[cols])
        np.testing.assert_allclose(fx[:, cols], ex, rtol=1e-14)
        np.testing.assert_allclose(fy[:, cols], ey, rtol=1e-14)
    # The rear tyre really is different: same slip and load, larger rear side force.
    same = plant.tyre_forces(np.zeros(4), np.full(4, 0.02), np.full(4, 4000.0), 1.0)[1]
    assert abs(same[2]) > 1.2 * abs(same[0])
