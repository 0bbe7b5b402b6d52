"""Import checks with a policy on the CarMaker log: glitches, unit mix-ups, time units."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from study.logs import LogError, import_logs, load_map, map_from_mapping
from vehicle.config import load_toml

ROOT = Path(__file__).resolve().parents[2]
LOG = ROOT / "tests/data/carmaker/lc_turning.csv"
MAP = ROOT / "examples/carmaker/map.toml"
VEHICLE = ROOT / "examples/carmaker/vehicle.toml"
#: Rows of the injected steering glitches (times 5.001, 15.001, 22.001 s at 100 Hz) [deg].
GLITCH_ROWS = (500, 1500, 2200)
GLITCH_DEG = 27_900.0


def _log(tmp_path: Path, edit=None) -> Path:
    raw = pd.read_csv(LOG)
    if edit is not None:
        edit(raw)
    path = tmp_path / "lc_turning.csv"
    raw.to_csv(path, index=False)
    return path


def _glitch(raw: pd.DataFrame) -> None:
    # A logger glitch on both front road-wheel columns: 27,900 deg at the steering wheel.
    from vehicle.params import load_vehicle

    ratio = load_vehicle(VEHICLE).steering_ratio
    for col in ("Car.SteerAngleFL", "Car.SteerAngleFR"):
        raw.loc[list(GLITCH_ROWS), col] = np.radians(GLITCH_DEG) / ratio


def _map(**changes) -> object:
    data = load_toml(MAP)
    for dotted, value in changes.items():
        *path, key = dotted.split(".")
        table = data
        for p in path:
            table = table.setdefault(p, {})
        if value is None:
            table.pop(key, None)
        else:
            table[key] = value
    return map_from_mapping(data, source=str(MAP))


def test_steering_glitches_are_marked_missing_by_default(tmp_path):
    clean = import_logs([LOG], MAP, VEHICLE)
    res = import_logs([_log(tmp_path, _glitch)], MAP, VEHICLE)
    [p] = [w.problem for w in res.warnings if w.channel == "steering_wheel_angle"]
    # Reported with count and times (the range check finds them: 27,900 deg is beyond the
    # vehicle file's maximum steering-wheel angle).
    assert re.search(r"\|steering_wheel_angle\| up to 2\.79e\+04 deg, beyond the limit "
                     r"515\.7 deg: 3 sample\(s\) at t = 5\.001, 15\.001, 22\.001 s; marked as "
                     r"missing", p), p
    s, c = res.dataset.samples, clean.dataset.samples
    assert np.abs(s["steering_wheel_angle"]).max() < np.radians(720)
    # Away from the glitches nothing changed; at them, the value is interpolated across.
    far = np.ones(len(s), bool)
    for t in (5.0, 15.0, 22.0):
        far &= np.abs(s["t"].to_numpy() - t) > 0.011
    np.testing.assert_array_equal(s["steering_wheel_angle"][far], c["steering_wheel_angle"][far])
    k = int(np.argmin(np.abs(s["t"].to_numpy() - 15.0)))
    assert abs(s["steering_wheel_angle"].iloc[k] - c["steering_wheel_angle"].iloc[k]) < 0.02
    # The policy is in the provenance.
    assert res.dataset.attrs["checks"]["range"] == "mark_missing"
    assert any("marked as missing" in w for w in res.dataset.attrs["warnings"])


def test_glitches_kept_or_refused_by_policy(tmp_path):
    path = _log(tmp_path, _glitch)
    kept = import_logs([path], _map(**{"checks.range": "keep", "checks.rate": "keep"}), VEHICLE)
    assert np.abs(kept.dataset.samples["steering_wheel_angle"]).max() > np.radians(20_000)
    assert any("kept as logged" in w.problem for w in kept.warnings)
    with pytest.raises(LogError, match="steering_wheel_angle: .*3 sample.*refused"):
        import_logs([path], _map(**{"checks.range": "refuse"}), VEHICLE)


def test_a_glitch_within_the_range_is_caught_by_the_rate(tmp_path):
    def small(raw):
        raw.loc[800, ["Car.SteerAngleFL", "Car.SteerAngleFR"]] += np.radians(300) / 16.0

    res = import_logs([_log(tmp_path, small)], MAP, VEHICLE)
    [p] = [w.problem for w in res.warnings if w.channel == "steering_wheel_angle"]
    assert "faster than 2000 deg/s: 1 sample(s) at t = 8.001 s; marked as missing" in p


@pytest.mark.parametrize(("column", "factor", "unit_in_map", "channel", "expected"), [
    ("Car.ay", 1 / 9.80665, None, "ay", "ay in g declared as m/s^2"),
    ("Car.vx", 3.6, None, "vx", "vx in km/h declared as m/s"),
    ("Car.YawRate", np.degrees(1.0), None, "yaw_rate", "yaw rate in deg/s declared as rad/s"),
    ("Car.SteerAngleFL", np.degrees(1.0), None, "steering_wheel_angle",
     "steering in deg declared as rad"),
])
def test_unit_mix_ups_are_found_from_the_data(tmp_path, column, factor, unit_in_map, channel,
                                              expected):
    def scale(raw):
        raw[column] = raw[column] * factor
        if column == "Car.SteerAngleFL":
            raw["Car.SteerAngleFR"] = raw["Car.SteerAngleFR"] * factor
        if column == "Car.vx":  # the truth speed is another column in a real log
            raw["Car.vx_truth"] = raw["Car.vx"] / factor

    path = _log(tmp_path, scale)
    changes = {}
    if column == "Car.vx":
        changes = {"truth.true_vx.column": "Car.vx_truth"}
    with pytest.raises(LogError, match=f"{channel}: .*{re.escape(expected)}; refused"):
        import_logs([path], _map(**changes), VEHICLE)


def test_the_clean_log_has_no_finding():
    res = import_logs([LOG], MAP, VEHICLE)
    assert res.warnings == ()


def test_time_in_ms_declared_as_s_is_refused(tmp_path):
    def ms(raw):
        raw["Time"] = raw["Time"] * 1000.0

    path = _log(tmp_path, ms)
    with pytest.raises(LogError, match=r"t: median time step 10 s with unit 's' \(0\.1 Hz\): "
                       "looks like ms declared as s; refused"):
        import_logs([path], _map(**{"segments": None}), VEHICLE)


def test_a_bad_policy_value_names_the_key():
    from vehicle.config import ConfigError

    with pytest.raises(ConfigError, match="checks.range: expected one of mark_missing, keep, "
                       "refuse, got 'drop'"):
        _map(**{"checks.range": "drop"})
    assert load_map(MAP).checks.range == "mark_missing"


def test_anti_alias_removes_what_would_fold_into_the_band_and_keeps_the_band():
    from study.logs.resample import anti_alias, resample, uniform_grid

    t = np.arange(0, 4.0, 1e-3)  # a 1 kHz log
    slow = np.sin(2 * np.pi * 2.0 * t)
    fast = np.sin(2 * np.pi * 450.0 * t)  # at 200 Hz it would alias to |450 - 2 x 200| = 50 Hz
    grid = uniform_grid(0.5, 3.5)  # away from the ends, where the filter settles
    truth = np.sin(2 * np.pi * 2.0 * grid)
    naive = resample(t, slow + fast, grid)
    assert np.sqrt(np.mean((naive - truth) ** 2)) > 0.5  # the alias is there without a filter
    filtered = resample(t, anti_alias(t, slow + fast), grid)
    # Butterworth order 4 at 80 Hz, forwards and backwards: 450 Hz is down by ~1e-12 and the
    # 2 Hz content passes with no delay (zero phase).
    np.testing.assert_allclose(filtered, truth, atol=1e-3)
    # A log at the grid rate or slower is not touched; NaNs stay "no measurement".
    t200 = np.arange(0, 1.0, 0.005)
    v = np.sin(t200)
    v[10] = np.nan
    out = anti_alias(t200, v)
    assert np.array_equal(out, v, equal_nan=True)
    gappy = slow + fast
    gappy[1000] = np.nan
    assert np.isnan(anti_alias(t, gappy)[1000])
