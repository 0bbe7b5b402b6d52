"""Log import: readers, bad files, conversions, resampling and the plausibility warnings."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import scipy.io

from study.logs import LogError, import_logs, map_from_mapping, read_log
from study.logs.readers import ReaderOptions
from study.logs.resample import monotonic_order, resample, uniform_grid
from vehicle.channels import TRUTH_NAMES
from vehicle.dataset import save_dataset
from vehicle.params import load_vehicle

RATE = 100.0
VX = 20.0  # m/s
F_HZ = 0.5


def _truth(t):
    """A weave at 20 m/s: yaw rate [rad/s], vy [m/s], ay = dvy/dt + r vx [m/s^2]."""
    w = 2 * math.pi * F_HZ
    r = 0.2 * np.sin(w * t)
    vy = 0.1 * np.sin(w * t)
    ay = 0.1 * w * np.cos(w * t) + r * VX
    return r, vy, ay


def _columns(n=401):
    t = np.arange(n) / RATE
    r, vy, ay = _truth(t)
    return {
        "Time": t,
        "Car.YawRate": np.degrees(r),               # deg/s
        "Car.ay": ay / 9.80665,                      # g
        "Car.vx": np.full(n, VX * 3.6),              # km/h
        "Car.SWA": np.degrees(0.5 * np.sin(2 * math.pi * F_HZ * t)),  # deg
        "Car.Gear": np.where(t < 2.0, 3.0, 4.0),
        "Car.vy": vy,                                # m/s
    }


def _map(with_time=True, **over):
    data = {
        "time": {"column": "Time", "unit": "s"},
        "channels": {
            "yaw_rate": {"column": "Car.YawRate", "unit": "deg/s"},
            "ay": {"column": "Car.ay", "unit": "g"},
            "vx": {"column": "Car.vx", "unit": "km/h"},
            "steering_wheel_angle": {"column": "Car.SWA", "unit": "deg"},
            "gear": {"column": "Car.Gear", "unit": "1"},
        },
        "truth": {"true_vy": {"column": "Car.vy", "unit": "m/s"},
                  "true_vx": {"column": "Car.vx", "unit": "km/h"}},
    }
    if not with_time:
        del data["time"]
    data.update(over)
    return map_from_mapping(data, source="test-map.toml")


def _write(fmt, path, cols):
    if fmt == "csv":
        pd.DataFrame(cols).to_csv(path, index=False)
    elif fmt == "parquet":
        pd.DataFrame(cols).to_parquet(path, index=False)
    elif fmt == "mat":
        car = {k.split(".", 1)[1]: v for k, v in cols.items() if k.startswith("Car.")}
        scipy.io.savemat(path, {"Time": cols["Time"], "Car": car})
    elif fmt == "mdf":
        from asammdf import MDF, Signal

        mdf = MDF(version="4.10")
        mdf.append([Signal(v, cols["Time"], name=k) for k, v in cols.items() if k != "Time"])
        mdf.save(path, overwrite=True)
        mdf.close()
    return path


SUFFIX = {"csv": ".csv", "parquet": ".parquet", "mat": ".mat", "mdf": ".mf4"}


@pytest.mark.parametrize("fmt", ["csv", "parquet", "mat", "mdf"])
def test_every_reader_gives_the_same_contract_dataset(tmp_path, fmt):
    path = _write(fmt, tmp_path / f"log{SUFFIX[fmt]}", _columns())
    raw = read_log(path)
    assert raw.format == fmt and "Car.YawRate" in raw.signals
    # MDF signals carry their own time stamps: its map needs no time column.
    res = import_logs([path], _map(with_time=fmt != "mdf"))
    s = res.dataset.samples
    given = ("steering_wheel_angle", "gear", "ay", "yaw_rate", "vx")
    assert list(s.columns) == ["run_id", "t", *given, *TRUTH_NAMES]  # sensor channels: given
    t = s["t"].to_numpy()
    assert t[0] == 0.0 and t[-1] == pytest.approx(4.0) and len(t) == 801
    np.testing.assert_allclose(np.diff(t), 0.005, atol=1e-12)
    r, vy, ay = _truth(t)
    # Linear interpolation of a 100 Hz sine: error below dt^2/8 max|f''|.
    np.testing.assert_allclose(s["yaw_rate"], r, atol=1e-4)
    np.testing.assert_allclose(s["ay"], ay, atol=2e-3)
    np.testing.assert_allclose(s["vx"], VX, rtol=1e-12)
    np.testing.assert_allclose(s["true_vy"], vy, atol=1e-4)
    np.testing.assert_allclose(s["true_sideslip"], np.arctan2(vy, VX), atol=1e-5)
    assert s["gear"].iloc[399] == 3.0 and s["gear"].iloc[400] == 4.0  # 1.995 s, 2.0 s: held
    assert set(s["gear"].unique()) == {3.0, 4.0}
    for absent in ("throttle", "engine_speed", "ax", "wheel_speed_fl"):
        assert absent not in s.columns
    for no_truth in ("true_roll", "true_yaw_rate", "mu"):
        assert s[no_truth].isna().all()
    assert res.channels == ("steering_wheel_angle", "gear", "ay", "yaw_rate", "vx")
    assert res.has_truth and res.warnings == ()
    assert res.dataset.attrs["log_channels"] == list(res.channels)


def test_dataset_is_saved_in_the_contract_layout(tmp_path):
    path = _write("csv", tmp_path / "log.csv", _columns())
    ds = import_logs([path], _map()).dataset
    folder = save_dataset(ds, tmp_path / "ds")
    pd.testing.assert_frame_equal(pd.read_parquet(folder / "samples.parquet"), ds.samples)
    runs = pd.read_parquet(folder / "runs.parquet")
    assert runs["speed_kmh"].iloc[0] == pytest.approx(72.0)
    assert runs["cell"].iloc[0] == "log" and runs["mu"].isna().all()


# --- bad files ------------------------------------------------------------------------------

def test_wrong_extension_is_an_error_naming_the_file(tmp_path):
    cols = _columns(20)
    pq_as_csv = _write("parquet", tmp_path / "a.csv", cols)
    csv_as_pq = _write("csv", tmp_path / "b.parquet", cols)
    csv_as_mdf = _write("csv", tmp_path / "c.mf4", cols)
    with pytest.raises(LogError, match=r"a\.csv: the extension says csv but the content is "
                                       "parquet"):
        read_log(pq_as_csv)
    with pytest.raises(LogError, match=r"b\.parquet: the extension says parquet but the "
                                       "content is csv"):
        read_log(csv_as_pq)
    with pytest.raises(LogError, match=r"c\.mf4: the extension says mdf but the content is csv"):
        import_logs([csv_as_mdf], _map())
    junk = tmp_path / "d.csv"
    junk.write_bytes(b"\x00\x01\x02binary")
    with pytest.raises(LogError, match=r"d\.csv: not a csv file"):
        read_log(junk)
    junk_mat = tmp_path / "e.mat"
    junk_mat.write_bytes(b"\x00\x01\x02 not matlab")
    with pytest.raises(LogError, match=r"e\.mat: not a readable MATLAB file"):
        read_log(junk_mat)


@pytest.mark.parametrize("suffix", [".csv", ".parquet", ".mat", ".mf4", ".log"])
def test_empty_file_is_an_error(tmp_path, suffix):
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    with pytest.raises(LogError, match=rf"empty{suffix}: empty file"):
        import_logs([path], _map())


def test_header_only_and_missing_file(tmp_path):
    path = tmp_path / "h.csv"
    path.write_text("Time,Car.YawRate\n")
    with pytest.raises(LogError, match=r"h\.csv: no data rows"):
        read_log(path)
    with pytest.raises(LogError, match=r"nope\.csv: file not found"):
        read_log(tmp_path / "nope.csv")


def test_reader_named_in_the_map(tmp_path):
    path = _write("csv", tmp_path / "log.dat", _columns(50))
    assert read_log(path, ReaderOptions(format="csv")).format == "csv"
    assert read_log(path).format == "csv"  # unknown extension: told from the content
    with pytest.raises(LogError, match="the map names reader 'parquet' but the file's content "
                                       "is csv"):
        import_logs([path], _map(reader={"format": "parquet"}))


def test_csv_options_unit_rows_delimiter_decimal(tmp_path):
    frame = pd.DataFrame(_columns(50))
    path = tmp_path / "units.csv"
    with open(path, "w") as fh:
        fh.write(",".join(frame.columns) + "\n" + ",".join(["s", "deg/s", "g", "km/h", "deg",
                                                            "-", "m/s"]) + "\n")
        frame.to_csv(fh, index=False, header=False)
    with pytest.raises(LogError, match=r"units\.csv: column 'Time' for time\.column is not "
                                       r"numeric \('s' in data row 1\).*skip_rows"):
        import_logs([path], _map())
    res = import_logs([path], _map(reader={"skip_rows": 1}))
    assert res.dataset.samples["vx"].iloc[0] == pytest.approx(VX)
    euro = tmp_path / "euro.csv"
    frame.to_csv(euro, index=False, sep=";", decimal=",")
    res = import_logs([euro], _map(reader={"decimal": ","}))
    assert res.dataset.samples["vx"].iloc[0] == pytest.approx(VX)


def test_missing_column_names_file_column_key_and_close_matches(tmp_path):
    path = _write("csv", tmp_path / "log.csv", _columns(20))
    cmap = _map()
    data = {"time": {"column": "Time", "unit": "s"},
            "channels": {"yaw_rate": {"column": "Car.YawRat", "unit": "deg/s"},
                         "ax": {"column": "Car.ax", "unit": "m/s^2"}}}
    with pytest.raises(LogError) as exc:
        import_logs([path], map_from_mapping(data, source="m.toml"))
    msg = str(exc.value)
    assert str(path) in msg
    assert "column 'Car.YawRat' for channels.yaw_rate not in the file (close: Car.YawRate" in msg
    assert "column 'Car.ax' for channels.ax not in the file" in msg
    assert "The file has 7 columns: Time, Car.YawRate" in msg
    assert cmap  # the good map still works on the same file
    assert import_logs([path], cmap).has_truth


def test_truth_missing_is_a_warning_not_an_error(tmp_path):
    path = _write("csv", tmp_path / "log.csv", _columns(50))
    res = import_logs([path], _map(truth={}))
    assert not res.has_truth
    assert res.dataset.samples["true_vy"].isna().all()
    [w] = res.warnings
    assert w.channel == "true_vy" and "no error metrics" in w.problem
    assert w.file == "test-map.toml"


# --- conversions ------------------------------------------------------------------------------

def test_road_wheel_angle_flip_offset_and_linear_wheel_speed(tmp_path):
    cols = _columns(50)
    cols["Delta.L"] = np.radians(cols["Car.SWA"]) / 16.0 + 0.001
    cols["Delta.R"] = np.radians(cols["Car.SWA"]) / 16.0 - 0.001
    cols["Yaw.CW"] = -cols["Car.YawRate"] + 0.5  # clockwise, with a bias of +0.5 deg/s
    cols["WS.FL"] = np.full(50, 36.0)  # km/h at the tyre
    path = _write("parquet", tmp_path / "log.parquet", cols)
    vp = load_vehicle("sedan_d")
    cmap = map_from_mapping({
        "time": {"column": "Time"},
        "channels": {"road_wheel_angle": {"column": ["Delta.L", "Delta.R"], "unit": "rad"},
                     "yaw_rate": {"column": "Yaw.CW", "unit": "deg/s", "flip": True,
                                  "offset": -0.5},
                     "wheel_speed_fl": {"column": "WS.FL", "unit": "km/h"}},
    })
    s = import_logs([path], cmap, vehicle=vp).dataset.samples
    t = s["t"].to_numpy()
    np.testing.assert_allclose(s["steering_wheel_angle"], 0.5 * np.sin(2 * math.pi * F_HZ * t),
                               atol=1e-3)
    np.testing.assert_allclose(s["yaw_rate"], _truth(t)[0], atol=1e-4)
    np.testing.assert_allclose(s["wheel_speed_fl"], 10.0 / vp.wheel_radius_m, rtol=1e-12)


def test_time_in_ms_and_truth_from_sideslip(tmp_path):
    cols = _columns(100)
    cols["Time"] = cols["Time"] * 1000.0
    cols["Beta"] = np.degrees(np.arctan(cols["Car.vy"] / VX))
    path = _write("csv", tmp_path / "log.csv", cols)
    cmap = _map(time={"column": "Time", "unit": "ms"},
                truth={"true_sideslip": {"column": "Beta", "unit": "deg"},
                       "true_vx": {"column": "Car.vx", "unit": "km/h"}})
    s = import_logs([path], cmap).dataset.samples
    assert s["t"].iloc[-1] == pytest.approx(0.99)
    np.testing.assert_allclose(s["true_vy"], _truth(s["t"].to_numpy())[1], atol=1e-4)


def test_segments_and_several_logs_make_cells(tmp_path):
    a = _write("csv", tmp_path / "a.csv", _columns())
    b = _write("parquet", tmp_path / "b.parquet", _columns())
    cmap = _map(segments=[{"name": "first", "start_s": 0.0, "end_s": 1.0},
                          {"name": "second", "start_s": 2.0, "end_s": 3.5}])
    ds = import_logs([a, b], cmap).dataset
    runs = ds.runs
    assert list(runs["run_id"]) == [0, 1, 2, 3]
    assert list(runs["segment"]) == ["first", "second"] * 2
    assert list(runs["log_file"]) == [str(a), str(a), str(b), str(b)]
    assert list(runs["cell"]) == ["a/first", "a/second", "b/first", "b/second"]
    assert ds.stream(1)["t"].iloc[0] == 2.0 and ds.stream(1)["t"].iloc[-1] == 3.5
    assert len(ds.stream(0)) == 201
    far = _map(segments=[{"name": "later", "start_s": 10.0, "end_s": 12.0}])
    with pytest.raises(LogError, match=r"a\.csv: segments\[0\] 'later' .* lies outside the log"):
        import_logs([a], far)


# --- plausibility -----------------------------------------------------------------------------

def _problems(res, channel):
    return [w.problem for w in res.warnings if w.channel == channel]


def test_yaw_rate_in_deg_s_declared_as_rad_s(tmp_path):
    path = _write("csv", tmp_path / "log.csv", _columns())
    cmap = _map()
    data = {"time": {"column": "Time"},
            "channels": {**{k: vars(v) | {"column": list(v.column)}
                            for k, v in cmap.channels.items()},
                         "yaw_rate": {"column": "Car.YawRate", "unit": "rad/s"}}}
    # A unit mix-up is refused by default (no sample of the channel is right) ...
    with pytest.raises(LogError, match=r"log\.csv: yaw_rate: ay is 0\.0175 x yaw rate x vx in "
                       r"cornering \(1 expected\): yaw rate in deg/s declared as rad/s; refused"):
        import_logs([path], map_from_mapping(data))
    # ... and imported with the warnings under the policy "keep".
    res = import_logs([path], map_from_mapping({**data, "checks": {"units": "keep"}}))
    found = _problems(res, "yaw_rate")
    assert any("yaw rate in deg/s declared as rad/s; kept as logged" in p for p in found)
    [p] = [p for p in found if "11.5 rad/s" in p]
    assert "looks like deg/s declared as rad/s" in p
    assert all(w.file == str(path) and w.column == "Car.YawRate"
               for w in res.warnings if w.channel == "yaw_rate")


def test_small_deg_s_yaw_rate_caught_by_the_kinematics(tmp_path):
    cols = _columns()
    cols["Car.YawRate"] = cols["Car.YawRate"] * 0.2  # 0.04 rad/s: 2.3 "rad/s" is not absurd
    cols["Car.ay"] = cols["Car.ay"] * 0.2 * 1.5
    cols["Car.vx"] = cols["Car.vx"] * 1.5
    path = _write("csv", tmp_path / "log.csv", cols)
    data = {"time": {"column": "Time"},
            "channels": {"yaw_rate": {"column": "Car.YawRate", "unit": "rad/s"},
                         "ay": {"column": "Car.ay", "unit": "g"},
                         "vx": {"column": "Car.vx", "unit": "km/h"}},
            "checks": {"units": "keep"}}
    found = _problems(import_logs([path], map_from_mapping(data)), "yaw_rate")
    # The consistency check names the mix-up; the older kinematic warning says it too.
    assert any("yaw rate in deg/s declared as rad/s; kept as logged" in p for p in found)
    [p] = [p for p in found if "yaw rate x vx is" in p]
    assert "yaw rate x vx is 5" in p and "looks like deg/s declared as rad/s" in p


def test_yaw_rate_sign_opposite_to_ay(tmp_path):
    cols = _columns()
    cols["Car.YawRate"] = -cols["Car.YawRate"]
    path = _write("csv", tmp_path / "log.csv", cols)
    [p] = _problems(import_logs([path], _map()), "yaw_rate")
    assert "opposite signs" in p and "sign flip" in p


def test_ay_beyond_2g(tmp_path):
    cols = _columns()
    cols["Car.ay"] = cols["Car.ay"] * 9.80665  # m/s^2 values, declared g
    path = _write("csv", tmp_path / "log.csv", cols)
    with pytest.raises(LogError, match="ay: ay is 9.81 x yaw rate x vx in cornering .* ay in "
                       "m/s.2 declared as g; refused"):
        import_logs([path], _map())
    # Peaks beyond the limit with the unit right: those samples are marked missing.
    cols = _columns()
    cols["Car.ay"][[100, 101]] = 3.0  # 3 g
    path = _write("csv", tmp_path / "peaks.csv", cols)
    res = import_logs([path], _map())
    [p] = _problems(res, "ay")
    assert ("|ay| up to 3 g, beyond the limit 2 g: 2 sample(s) at t = 1.000, 1.010 s; marked "
            "as missing") in p


def test_time_stamps_backwards_duplicated_and_gaps(tmp_path):
    frame = pd.DataFrame(_columns())
    rows = list(range(len(frame)))
    rows[10], rows[11] = rows[11], rows[10]      # one step backwards
    rows.insert(50, 50)                          # one duplicated stamp
    del rows[200:220]                            # a 0.21 s gap
    path = tmp_path / "log.csv"
    frame.iloc[rows].to_csv(path, index=False)
    res = import_logs([path], _map())
    problems = _problems(res, "t")
    assert len(problems) == 3
    assert "not monotonic: 1 step(s) backwards, first at row 11" in problems[0]
    assert "1 duplicated time stamp(s), first 0.5 s" in problems[1]
    assert "1 gap(s) longer than 0.025 s, the longest 0.21 s at 1.98 s" in problems[2]
    t = res.dataset.samples["t"].to_numpy()
    np.testing.assert_allclose(np.diff(t), 0.005, atol=1e-12)
    np.testing.assert_allclose(res.dataset.samples["yaw_rate"].iloc[:300],
                               _truth(t[:300])[0], atol=1e-4)


def test_non_finite_samples_and_speed_jump(tmp_path):
    cols = _columns()
    cols["Car.ay"][100] = np.nan
    cols["Car.vx"][-1] = 0.0  # a padding row, as CarMaker's export has
    path = _write("csv", tmp_path / "log.csv", cols)
    res = import_logs([path], _map())
    assert any("1 of 401 samples not finite" in p for p in _problems(res, "channels.ay"))
    assert any("faster than 2 g" in p for p in _problems(res, "vx"))
    assert np.isfinite(res.dataset.samples["ay"]).all()
    cut = _map(segments=[{"name": "all but the last row", "start_s": 0.0, "end_s": 3.98}])
    assert not _problems(import_logs([path], cut), "vx")


# --- resampling -------------------------------------------------------------------------------

def test_uniform_grid_sits_on_multiples_of_5_ms():
    g = uniform_grid(0.001, 30.5)
    assert g[0] == 0.005 and g[-1] == 30.5 and len(g) == 6100
    np.testing.assert_array_equal(g, np.arange(1, 6101) / 200.0)
    assert len(uniform_grid(0.0, 1.0)) == 201


def test_resample_linear_hold_and_no_extrapolation():
    t = np.array([0.0, 0.01, 0.02, 0.03])
    v = np.array([0.0, 1.0, 2.0, 3.0])
    grid = np.array([-0.005, 0.0, 0.005, 0.015, 0.03, 0.035])
    lin = resample(t, v, grid)
    np.testing.assert_allclose(lin[1:5], [0.0, 0.5, 1.5, 3.0])
    assert np.isnan(lin[0]) and np.isnan(lin[5])
    held = resample(t, v, grid, hold=True)
    np.testing.assert_allclose(held[1:5], [0.0, 0.0, 1.0, 3.0])
    assert np.isnan(held[0]) and np.isnan(held[5])
    v_nan = v.copy()
    v_nan[1] = np.nan
    np.testing.assert_allclose(resample(t, v_nan, grid)[2:4], [0.5, 1.5])  # across the hole
    assert np.isnan(resample(t, np.full(4, np.nan), grid)).all()


def test_monotonic_order_keeps_the_first_of_equal_stamps():
    t = np.array([0.0, 0.02, 0.01, 0.02, 0.03])
    assert list(monotonic_order(t)) == [0, 2, 1, 4]


def test_selection_names_the_missing_channels():
    # The one selection (study.tasks) decides for logs too: the default list skips what the
    # channels cannot feed, naming the channels; a name asked for explicitly is an error.
    from study.tasks import select_estimators
    from vehicle.config import ConfigError

    entries, skipped = select_estimators(None, channels=["ay", "yaw_rate", "vx"])
    assert "kinematic" in [e.name for e in entries]
    assert skipped["ekf"] == ("needs channel(s) steering_wheel_angle, ax, which the streams "
                              "lack")
    assert skipped["luenberger"] == ("needs channel(s) steering_wheel_angle, which the streams "
                                     "lack")
    with pytest.raises(ConfigError, match="'ekf' needs channel"):
        select_estimators(["kinematic", "ekf"], channels=["ay", "yaw_rate", "vx"])


def test_a_log_driven_in_reverse_throughout_is_named_in_the_warnings(tmp_path):
    """Issue 21: vx < 0 everywhere gave vy = 0 from every estimator, with no warning."""
    cols = _columns()
    cols["Car.vx"] = -cols["Car.vx"]
    path = _write("csv", tmp_path / "log.csv", cols)
    res = import_logs([path], _map())
    found = [w for w in res.warnings if w.channel == "vx" and "driven in reverse" in w.problem]
    assert len(found) == 1 and "100 % of the samples" in found[0].problem
    # A forward log has no such warning.
    plain = import_logs([_write("csv", tmp_path / "fwd.csv", _columns())], _map())
    assert not [w for w in plain.warnings if "driven in reverse" in w.problem]
