"""Channel-map validation: every bad entry is a ConfigError naming the map and the key."""

from __future__ import annotations

import pytest

from study.logs.channel_map import load_map, map_from_mapping
from vehicle.config import ConfigError


def _base(**extra):
    data = {"time": {"column": "t", "unit": "s"},
            "channels": {"yaw_rate": {"column": "r", "unit": "deg/s"},
                         "ay": {"column": "ay", "unit": "g"}},
            "truth": {"true_vy": {"column": "vy", "unit": "m/s"}}}
    for key, value in extra.items():
        data[key] = value
    return data


def test_valid_map():
    data = _base()
    data["channels"]["road_wheel_angle"] = {"column": ["a", "b"], "unit": "deg", "flip": True,
                                            "offset": 0.5}
    data["segments"] = [{"name": "one", "start_s": 0.0, "end_s": 1.0}]
    m = map_from_mapping(data, source="m.toml")
    assert m.channels["yaw_rate"].column == ("r",)
    assert m.channels["road_wheel_angle"].column == ("a", "b")
    assert m.channels["road_wheel_angle"].flip and m.channels["road_wheel_angle"].offset == 0.5
    assert m.sensor_channels == ("steering_wheel_angle", "ay", "yaw_rate")
    assert m.has_truth_vy and m.source == "m.toml"
    assert m.segments[0].name == "one"


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d["channels"].update(yawrate={"column": "r", "unit": "rad/s"}),
     r"m\.toml: channels\.yawrate: unknown channel; known channels: .*yaw_rate"),
    (lambda d: d["channels"]["yaw_rate"].update(unit="deg/sec"),
     r"m\.toml: channels\.yaw_rate\.unit: unknown unit 'deg/sec'; known units: rad, deg, "),
    (lambda d: d["channels"]["yaw_rate"].update(unit="km/h"),
     r"channels\.yaw_rate\.unit: unit 'km/h' does not convert to 'rad/s'"),
    (lambda d: d["channels"]["yaw_rate"].update(colum="x"),
     r"channels\.yaw_rate\.colum: unknown key"),
    (lambda d: d["channels"]["yaw_rate"].pop("unit"),
     r"channels\.yaw_rate\.unit: missing required key"),
    (lambda d: d["channels"]["yaw_rate"].update(column=[]),
     r"channels\.yaw_rate\.column: expected a column name or a non-empty list"),
    (lambda d: d["channels"]["yaw_rate"].update(flip="yes"),
     r"channels\.yaw_rate\.flip: expected true or false"),
    (lambda d: d["channels"].update(steering_wheel_angle={"column": "s", "unit": "deg"},
                                    road_wheel_angle={"column": "d", "unit": "deg"}),
     r"give either steering_wheel_angle or road_wheel_angle"),
    (lambda d: d.update(truth={"true_sideslip": {"column": "b", "unit": "deg"}}),
     r"truth\.true_sideslip: .*needs truth\.true_vx"),
    (lambda d: d["truth"].update(vy={"column": "b", "unit": "m/s"}),
     r"truth\.vy: unknown channel; known channels: true_vx, true_vy"),
    (lambda d: d.update(channels={}), r"channels: the map gives no channel"),
    (lambda d: d.update(chanels={}), r"chanels: unknown table"),
    (lambda d: d.update(reader={"format": "xlsx"}), r"reader\.format: expected one of csv"),
    (lambda d: d.update(time={"column": "t", "unit": "min"}), r"time\.unit: unknown unit"),
    (lambda d: d.update(segments=[{"name": "a", "start_s": 2.0, "end_s": 1.0}]),
     r"segments\[0\]: end_s = 1.0 s must be after start_s"),
    (lambda d: d.update(segments=[{"name": "a", "start_s": 0.0, "end_s": 1.0},
                                  {"name": "a", "start_s": 1.0, "end_s": 2.0}]),
     r"segments\[1\]\.name: 'a' used twice"),
    (lambda d: d.update(run={"mu": 3.0}), r"run\.mu: expected > 0 and <= 1.5"),
])
def test_bad_map_entries(edit, message):
    data = _base()
    edit(data)
    with pytest.raises(ConfigError, match=message):
        map_from_mapping(data, source="m.toml")


def test_map_file_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="missing.toml: file not found"):
        load_map(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[channels\n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_map(bad)
    ok = tmp_path / "ok.toml"
    ok.write_text('[channels.vx]\ncolumn = "v"\nunit = "km/h"\n')
    assert load_map(ok).source == str(ok)
