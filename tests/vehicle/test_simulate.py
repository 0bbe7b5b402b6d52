"""Batch simulation, datasets on disk, reproducibility and the reference DLC course."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from vehicle.channels import SENSOR_NAMES, TRUTH_NAMES
from vehicle.dataset import dataset_hash, load_dataset, save_dataset
from vehicle.grids import dlc_grid, grid, jturn_grid
from vehicle.manoeuvres import Iso3888Course, Scenario
from vehicle.simulate import simulate

SHORT = [
    Scenario(manoeuvre="jturn", speed_kmh=60, mu=0.5, steering_wheel_angle_deg=90,
             duration_s=3.0, seed=11),
    Scenario(manoeuvre="sine", speed_kmh=80, mu=1.0, steering_wheel_angle_deg=40,
             duration_s=2.5, seed=12),
    Scenario(manoeuvre="jturn", speed_kmh=40, mu=1.0, steering_wheel_angle_deg=40,
             direction="right", duration_s=3.0, seed=13),
]


@pytest.fixture(scope="module")
def short_ds():
    return simulate(SHORT, workers=1)


def test_dataset_layout(short_ds):
    ds = short_ds
    assert list(ds.runs["run_id"]) == [0, 1, 2]
    assert list(ds.samples.columns) == ["run_id", "t", *SENSOR_NAMES, *TRUTH_NAMES]
    for i, s in enumerate(SHORT):
        st = ds.stream(i)
        assert len(st) == round(s.record_duration_s * 200) + 1
        np.testing.assert_allclose(np.diff(st["t"]), 0.005, atol=1e-12)
        assert st[list(SENSOR_NAMES) + list(TRUTH_NAMES)].notna().all().all()
        assert (st["mu"] == s.mu).all()
    assert (ds.runs["cone_hits"] == -1).all()  # no cones outside a DLC


def test_same_seed_same_bits_whatever_the_batching(short_ds):
    """Alone, in another batch composition, or on two worker processes: identical data."""
    alone = simulate([SHORT[2]], workers=1)
    pd.testing.assert_frame_equal(
        alone.samples.drop(columns="run_id"),
        short_ds.stream(2).drop(columns="run_id"), check_exact=True)
    two = simulate(SHORT, workers=2)
    pd.testing.assert_frame_equal(two.samples, short_ds.samples, check_exact=True)
    assert dataset_hash(two) == dataset_hash(short_ds)


def test_other_seed_changes_sensors_not_truth(short_ds):
    import dataclasses

    other = simulate([dataclasses.replace(SHORT[0], seed=99)], workers=1)
    a, b = short_ds.stream(0), other.stream(0)
    np.testing.assert_array_equal(a[list(TRUTH_NAMES)].to_numpy(), b[list(TRUTH_NAMES)].to_numpy())
    assert not np.array_equal(a["yaw_rate"].to_numpy(), b["yaw_rate"].to_numpy())


def test_save_load_round_trip(short_ds, tmp_path):
    folder = save_dataset(short_ds, tmp_path / "ds")
    back = load_dataset(folder)
    pd.testing.assert_frame_equal(back.samples, short_ds.samples)
    pd.testing.assert_frame_equal(back.runs, short_ds.runs)
    assert back.attrs["hash"] == dataset_hash(short_ds)
    # Rewriting replaces the folder atomically and leaves no temporary folder behind.
    save_dataset(short_ds, folder)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_interrupted_save_leaves_nothing(short_ds, tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pd.DataFrame, "to_parquet", boom)
    with pytest.raises(KeyboardInterrupt):
        save_dataset(short_ds, tmp_path / "ds")
    assert list(tmp_path.iterdir()) == []


def test_load_dataset_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="runs.parquet"):
        load_dataset(tmp_path)
    pd.DataFrame({"run_id": [0]}).to_parquet(tmp_path / "runs.parquet")
    pd.DataFrame({"run_id": [0], "t": [0.0]}).to_parquet(tmp_path / "samples.parquet")
    with pytest.raises(ValueError, match="manoeuvre"):
        load_dataset(tmp_path)
    runs = {"run_id": [0], "manoeuvre": ["log"], "speed_kmh": [50.0], "mu": [1.0], "seed": [0]}
    pd.DataFrame(runs).to_parquet(tmp_path / "runs.parquet")
    with pytest.raises(ValueError, match="no sensor column"):
        load_dataset(tmp_path)
    pd.DataFrame({"run_id": [0], "t": [0.0], "ay": [0.1], "speed": [3.0]}).to_parquet(
        tmp_path / "samples.parquet")
    with pytest.raises(ValueError, match="unknown column 'speed'"):
        load_dataset(tmp_path)
    # A log with a subset of the sensors loads.
    pd.DataFrame({"run_id": [0], "t": [0.0], "ay": [0.1]}).to_parquet(
        tmp_path / "samples.parquet")
    assert list(load_dataset(tmp_path).samples.columns) == ["run_id", "t", "ay"]


def test_reference_grids():
    train = grid("train")
    assert len(train) == 440
    total = sum(s.record_duration_s for s in train)
    assert total == pytest.approx(88 * 60 + 16, rel=0.01)  # reference: 1 h 28 min 16 s
    assert {s.steering_wheel_angle_deg for s in train} == {40.0, 60.0, 90.0, 100.0, 120.0}
    assert len({s.seed for s in train}) == 440
    test = grid("test")
    assert len(test) == 12
    durations = {s.speed_kmh: s.record_duration_s for s in test}
    # Reference record lengths: about 50 s at 30 km/h, 30 s at 50 km/h, 22 s at 70 km/h.
    assert durations[30.0] == pytest.approx(50, abs=2)
    assert durations[50.0] == pytest.approx(30, abs=2)
    assert durations[70.0] == pytest.approx(22, abs=2)
    assert len(jturn_grid(angles_deg=(60.0,), speeds_kmh=(50.0,), mus=(1.0,))) == 2
    assert len(dlc_grid(speeds_kmh=(50.0,), mus=(1.0, 0.3))) == 2


def test_iso3888_course_geometry():
    c = Iso3888Course(1.8)
    w1, w3, w5 = c.lane_widths_m
    assert (w1, w3, w5) == pytest.approx((1.1 * 1.8 + 0.25, 1.2 * 1.8 + 0.25, 1.3 * 1.8 + 0.25))
    secs = c.gated_sections(0.0, 1.0)
    assert [round(x1 - x0, 6) for x0, x1, _, _ in secs] == [15.0, 25.0, 15.0]
    assert secs[1][0] - secs[0][1] == pytest.approx(30.0)
    # The 3.5 m offset between the outer (right-hand) cone lines of sections 1 and 3.
    assert (secs[1][2] - w3 / 2) - (secs[0][2] - w1 / 2) == pytest.approx(3.5)
    cones = c.cones(0.0, -1.0)
    assert cones[:, 1].min() < -3.5  # a right-hand change mirrors the course


@pytest.mark.parametrize("run_id", [0, 1])
def test_dlc_passes_every_gate_at_30_and_50_on_dry(reference_dlc, run_id):
    """The reference records at 30 and 50 km/h on mu = 1.0: no cone hit, both changes made."""
    ds = reference_dlc
    assert ds.runs.loc[run_id, "cone_hits"] == 0
    st = ds.stream(run_id)
    r = st["true_yaw_rate"].to_numpy()
    assert r.max() > 0.1 and r.min() < -0.1  # it did steer both ways
    assert np.abs(st["true_vy"]).max() < 1.0


def test_dataset_module_loads_no_plant():
    """A log reader imports ``vehicle.dataset``; that must not load the simulator or plant."""
    import subprocess
    import sys

    code = ("import sys, vehicle.dataset; "
            "print(','.join(m for m in ('vehicle.plant', 'vehicle.simulate', 'vehicle.tyre', "
            "'vehicle.sensors', 'vehicle.driver', 'vehicle.powertrain') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == ""
    from vehicle.dataset import Dataset
    from vehicle.simulate import Dataset as Reexported

    assert Reexported is Dataset


def test_record_length_off_the_5ms_grid():
    """A record whose length is not a multiple of 5 ms (a DLC at a drawn speed: 7.459 s) has
    truth and sensor channels on the same grid, up to its end."""
    from vehicle.manoeuvres import Scenario
    from vehicle.simulate import simulate

    s = Scenario(manoeuvre="jturn", speed_kmh=50.0, mu=1.0, steering_wheel_angle_deg=30.0,
                 duration_s=3.459, seed=1)
    ds = simulate([s], vehicle="sedan_d", workers=1)
    t = ds.samples["t"].to_numpy()
    assert len(t) == 692  # 0 .. 3.455 s at 200 Hz
    assert abs(t[-1] - 3.455) < 1e-9


def test_save_dataset_never_replaces_what_is_not_a_dataset(tmp_path):
    """Issue 12: save_dataset deleted a non-dataset folder's contents and moved a file aside."""
    from vehicle.dataset import load_dataset, save_dataset
    from vehicle.grids import grid
    from vehicle.simulate import simulate

    ds = simulate(grid("smoke")[:1], vehicle="sedan_d", workers=1)
    user = tmp_path / "thesis"
    (user / "sub").mkdir(parents=True)
    (user / "thesis.txt").write_text("mine")
    (user / "sub" / "data.csv").write_text("1,2")
    with pytest.raises(FileExistsError, match="not a dataset folder"):
        save_dataset(ds, user)
    assert (user / "thesis.txt").read_text() == "mine"
    assert (user / "sub" / "data.csv").read_text() == "1,2"
    a_file = tmp_path / "notes.txt"
    a_file.write_text("keep")
    with pytest.raises(FileExistsError, match="is a file"):
        save_dataset(ds, a_file)
    assert a_file.read_text() == "keep" and not (tmp_path / ".notes.txt.old").exists()
    # A dataset folder is replaced; a user's folder of the old backup name is left alone.
    target = tmp_path / "ds"
    backup = tmp_path / ".ds.old"
    backup.mkdir()
    (backup / "x").write_text("user's")
    save_dataset(ds, target)
    save_dataset(ds, target)
    assert (backup / "x").read_text() == "user's"
    assert len(load_dataset(target).runs) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [".ds.old", "ds", "notes.txt",
                                                          "thesis"]


def test_dataset_hash_is_of_the_values_not_of_pandas():
    """The same values give the same hash whatever pandas stores them as (object or string
    text, any index), and the hash of a fixed table is pinned: pandas' own
    ``hash_pandas_object`` hashed these differently under pandas 2 and 3."""
    from vehicle.simulate import Dataset

    runs = pd.DataFrame({"run_id": [0, 1], "manoeuvre": ["jturn", "dlc"], "mu": [1.0, 0.3]})
    samples = pd.DataFrame({"run_id": [0, 0, 1], "t": [0.0, 0.005, 0.0],
                            "true_vy": [0.1, -0.2, np.nan]})
    ds = Dataset(runs=runs, samples=samples)
    as_object = Dataset(runs=runs.astype({"manoeuvre": object}).set_index(np.array([5, 6])),
                        samples=samples)
    assert dataset_hash(ds) == dataset_hash(as_object)
    assert dataset_hash(ds) == (
        "aadef4de8613fb593ce95cac9131259a0415fcc0d379e298605e38a0be536f3f")
    moved = samples.copy()
    moved.loc[1, "true_vy"] = np.nextafter(-0.2, 0)
    assert dataset_hash(Dataset(runs=runs, samples=moved)) != dataset_hash(ds)
