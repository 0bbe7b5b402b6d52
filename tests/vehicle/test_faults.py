"""Sensor faults (vehicle.faults): each fault's rate and size against its spec, seeding,
validation, and the untouched output without faults.

Rates are Poisson counts: with N expected events the count's std is sqrt(N); we allow 5 std.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from vehicle.channels import SENSOR_NAMES, WHEEL_SPEED_NAMES
from vehicle.config import ConfigError, to_mapping
from vehicle.faults import (
    DrivingVibration,
    Dropout,
    IdleVibration,
    Misalignment,
    Offset,
    Spike,
    Stuck,
    VxWander,
    WheelSpeedQuantisation,
    apply_faults,
    driving_vibration_std,
    fault_from_mapping,
)
from vehicle.params import load_vehicle
from vehicle.sensors import load_sensor_spec, measure, sensor_spec_from_mapping

RATE_HZ = 200.0
N_RUNS, DURATION_S = 8, 300.0
T = np.arange(int(DURATION_S * RATE_HZ)) / RATE_HZ


def channels(vx: float = 20.0, ay: float = 0.0, ax: float = 0.0):
    c = {n: np.zeros((N_RUNS, T.size)) for n in SENSOR_NAMES}
    c["vx"][:] = vx
    c["ay"][:] = ay
    c["ax"][:] = ax
    for w in WHEEL_SPEED_NAMES:
        c[w][:] = vx / 0.31
    c["steering_wheel_angle"][:] = 0.01
    return c


SEEDS = list(range(100, 100 + N_RUNS))


def _runs(mask: np.ndarray) -> tuple[int, np.ndarray]:
    """(number of runs of True, their lengths) over all rows of a boolean array."""
    lengths = []
    for row in mask:
        d = np.diff(np.concatenate([[0], row.astype(int), [0]]))
        lengths += list(np.flatnonzero(d == -1) - np.flatnonzero(d == 1))
    return len(lengths), np.array(lengths)


def _rate_ok(count: int, rate: float) -> bool:
    expected = rate * DURATION_S * N_RUNS
    return abs(count - expected) < 5 * math.sqrt(expected)


def test_fixed_value_spike_rate_length_and_value():
    f = Spike(channel="steering_wheel_angle", fixed_value=486.95, rate_per_s=0.05,
              min_samples=4, max_samples=10)
    out = apply_faults(T, channels(), [f], SEEDS)["steering_wheel_angle"]
    hit = out == 486.95
    assert np.all((out == 0.01) | hit)  # nothing else touched
    count, lengths = _runs(hit)
    # Overlapping events merge, so allow the few merged ones (expected overlap < 1 %).
    assert _rate_ok(count, f.rate_per_s)
    assert lengths.min() >= 4 and np.percentile(lengths, 99) <= 10


def test_random_spike_size_std():
    f = Spike(channel="yaw_rate", size=0.5, rate_per_s=0.2, min_samples=1, max_samples=1)
    out = apply_faults(T, channels(), [f], SEEDS)["yaw_rate"]
    v = out[out != 0]
    assert _rate_ok(v.size, f.rate_per_s)
    assert np.std(v) == pytest.approx(0.5, rel=5 / math.sqrt(2 * v.size))


@pytest.mark.parametrize("channel", ["ay", "all"])
def test_dropout_rate_and_nan(channel):
    f = Dropout(channel=channel, rate_per_s=0.05, min_samples=2, max_samples=40)
    out = apply_faults(T, channels(), [f], SEEDS)
    miss = np.isnan(out["ay"])
    count, lengths = _runs(miss)
    assert _rate_ok(count, f.rate_per_s)
    assert lengths.min() >= 2
    # Mean length of uniform 2..40 is 21 samples (merging makes a few longer).
    assert lengths.mean() == pytest.approx(21, rel=0.15)
    others = [n for n in SENSOR_NAMES if n != "ay"]
    if channel == "all":
        assert all(np.array_equal(np.isnan(out[n]), miss) for n in others)
    else:
        assert not any(np.isnan(out[n]).any() for n in others)


def test_stuck_holds_the_onset_value():
    c = channels()
    c["wheel_speed_rl"][:] = 60.0 + np.sin(T)[None, :]
    f = Stuck(channel="wheel_speed_rl", rate_per_s=0.02, min_samples=20, max_samples=200)
    out = apply_faults(T, c, [f], SEEDS)["wheel_speed_rl"]
    changed = out != c["wheel_speed_rl"]
    count, _ = _runs(changed)
    assert _rate_ok(count, f.rate_per_s)
    # Held values are constant within an event: the derivative is 0 wherever changed.
    held = changed[:, 1:] & changed[:, :-1]
    assert np.all(np.diff(out, axis=1)[held] == 0)


def test_offset_step_and_drift():
    f = Offset(channel="ay", step=0.2, step_time_s=100.0, drift_per_s=0.002)
    out = apply_faults(T, channels(), [f], SEEDS)["ay"]
    expected = np.where(T >= 100.0, 0.2, 0.0) + 0.002 * T
    assert np.allclose(out, expected[None, :], atol=1e-12)
    rnd = apply_faults(T, channels(), [Offset(channel="yaw_rate", step=0.01)], SEEDS)["yaw_rate"]
    onsets = (rnd > 0).argmax(axis=1) / RATE_HZ
    assert len(set(onsets)) == N_RUNS and 0 <= onsets.min() and onsets.max() < DURATION_S


def test_misalignment_rotates_and_adds_gravity():
    f = Misalignment(yaw_rad=0.1, roll_rad=0.05)
    out = apply_faults(T, channels(ax=2.0, ay=1.0), [f], SEEDS)
    c, s = math.cos(0.1), math.sin(0.1)
    assert np.allclose(out["ax"], c * 2.0 + s * 1.0)
    assert np.allclose(out["ay"], math.cos(0.05) * (-s * 2.0 + c * 1.0) + 9.81 * math.sin(0.05))
    # Rotation keeps the horizontal magnitude when roll is 0.
    yaw_only = apply_faults(T, channels(ax=2.0, ay=1.0), [Misalignment(yaw_rad=0.3)], SEEDS)
    assert np.allclose(np.hypot(yaw_only["ax"], yaw_only["ay"]), math.hypot(2.0, 1.0))


def test_idle_vibration_only_at_rest_with_its_std_and_peak():
    c = channels(vx=0.0)
    c["vx"][:, T.size // 2:] = 10.0  # second half moving
    out = apply_faults(T, c, [IdleVibration()], SEEDS)["ay"]
    rest, moving = out[:, : T.size // 2], out[:, T.size // 2:]
    assert np.all(moving == 0)
    assert np.abs(rest).max() <= 15.0 and np.abs(rest).max() > 14.0
    # Std of a normal(4) clipped at 15 (3.75 sigma): 4 * 0.9990.
    assert np.std(rest) == pytest.approx(4.0 * 0.999, rel=5 / math.sqrt(2 * rest.size))


def test_driving_vibration_std_and_peak_on_a_long_record():
    f = DrivingVibration()
    noise = apply_faults(T, channels(), [f], SEEDS)["ay"]  # true ay 0: the output is noise
    n = noise.size  # 8 runs x 300 s at 200 Hz
    # The mixture's 4th moment is larger than a normal's: the std's standard error is
    # sqrt(kurtosis - 1) / (2 sqrt(n)) relative, with kurtosis estimated from the draw.
    kurt = np.mean(noise**4) / np.mean(noise**2) ** 2
    std = driving_vibration_std(f)
    assert 3.85 < std < 4.0  # the clip takes a little of the 4 m/s^2
    assert np.std(noise) == pytest.approx(std, rel=5 * math.sqrt(kurt - 1) / (2 * math.sqrt(n)))
    assert np.mean(noise) == pytest.approx(0.0, abs=5 * std / math.sqrt(n))
    # Peaks: every run reaches the clip, nothing beyond it; the share at the clip is the
    # mixture's P(|X| >= 15) within 5 binomial standard deviations.
    assert np.all(np.abs(noise).max(axis=1) == f.peak)
    s = f.core_std
    p_clip = ((1 - f.burst_fraction) * math.erfc(f.peak / s / math.sqrt(2))
              + f.burst_fraction * math.erfc(f.peak / (f.burst_scale * s) / math.sqrt(2)))
    at_clip = np.mean(np.abs(noise) >= f.peak)
    assert at_clip == pytest.approx(p_clip, abs=5 * math.sqrt(p_clip / n))
    # Heavier-tailed than a normal of the same std (kurtosis 3): the bursts.
    assert kurt > 3.5


def test_driving_vibration_at_rest_and_at_speed_alike():
    c = channels(vx=0.0)
    c["vx"][:, T.size // 2:] = 30.0  # second half at 108 km/h
    c["ay"][:, T.size // 2:] = 5.0
    out = apply_faults(T, c, [DrivingVibration()], SEEDS)["ay"]
    rest, moving = out[:, : T.size // 2], out[:, T.size // 2:] - 5.0
    # Same law in both halves: the stds agree within 5 standard errors of their difference.
    se = np.std(rest) * math.sqrt(2.0 / rest.size) * 2
    assert abs(np.std(rest) - np.std(moving)) < 5 * se
    assert np.abs(moving).max() == 15.0 and np.abs(rest).max() == 15.0
    assert np.mean(moving) == pytest.approx(0.0, abs=0.05)  # added to the signal, unbiased


def test_driving_vibration_seed_streams_are_independent():
    f = DrivingVibration()
    out = apply_faults(T, channels(), [f], SEEDS)["ay"]
    # Runs of different seeds: sample correlations of independent series, |r| < 5 / sqrt(n).
    r = np.corrcoef(out)
    off = r[~np.eye(N_RUNS, dtype=bool)]
    assert np.abs(off).max() < 5 / math.sqrt(T.size)
    # A run's noise is its own alone or in any batch, and depends on its seed only.
    one = apply_faults(T, {k: v[5:6] for k, v in channels().items()}, [f], SEEDS[5:6])["ay"]
    assert np.array_equal(one[0], out[5])
    # The layer's position in the list selects its sub-stream: a second copy is not the first.
    two = apply_faults(T, channels(), [f, f], SEEDS)["ay"]
    second = two - out
    assert abs(np.corrcoef(out[0], second[0])[0, 1]) < 5 / math.sqrt(T.size)
    # Consecutive samples are uncorrelated (white).
    lag1 = np.mean([np.corrcoef(x[:-1], x[1:])[0, 1] for x in out])
    assert abs(lag1) < 5 / math.sqrt(out.size)
    # Only the chosen channel changes.
    assert np.all(apply_faults(T, channels(), [f], SEEDS)["ax"] == 0)


def test_driving_vibration_validation_names_key_unit_range_value():
    with pytest.raises(ConfigError, match=r"^std: expected > 0 and <= 50 \[m/s\^2\], got -1\.0$"):
        DrivingVibration(std=-1.0)
    with pytest.raises(ConfigError, match=r"burst_fraction: expected >= 0 and < 1 \[1\], got 1\.5"):
        DrivingVibration(burst_fraction=1.5)
    with pytest.raises(ConfigError, match=r"burst_scale: expected >= 1"):
        DrivingVibration(burst_scale=0.5)
    with pytest.raises(ConfigError, match="channel: expected one of ax, ay, got 'yaw_rate'"):
        DrivingVibration(channel="yaw_rate")
    base = to_mapping(load_sensor_spec())
    base.pop("faults")
    with pytest.raises(ConfigError, match=r"^faults\[0\]\.peak: expected > 0 and <= 200 "
                       r"\[m/s\^2\], got 0\.0$"):
        sensor_spec_from_mapping({**base, "faults": [{"kind": "driving_vibration",
                                                      "peak": 0.0}]})
    spec = sensor_spec_from_mapping({**base, "faults": [{"kind": "driving_vibration"}]})
    assert sensor_spec_from_mapping(to_mapping(spec)) == spec


def test_vx_wander_amplitude_at_rest():
    c = channels(vx=0.0)
    out = apply_faults(T, c, [VxWander()], SEEDS)["vx"]
    assert np.allclose(np.abs(out).max(axis=1), 0.013)
    # Smooth: sample-to-sample steps far below the amplitude (0.5 Hz corner at 200 Hz).
    assert np.abs(np.diff(out, axis=1)).max() < 0.013 * 0.1
    moving = apply_faults(T, channels(vx=5.0), [VxWander()], SEEDS)["vx"]
    assert np.all(moving == 5.0)


def test_wheel_speed_quantisation_at_low_speed():
    f = WheelSpeedQuantisation()
    c = channels()
    speeds = np.linspace(0.0, 5.0, T.size)  # ground speed, m/s
    for w in WHEEL_SPEED_NAMES:
        c[w][:] = speeds / f.wheel_radius_m
    out = apply_faults(T, c, [f], SEEDS)["wheel_speed_fl"][0]
    slow = speeds < f.below_speed_m_s
    q = out[slow] / f.step_rad_s
    assert np.allclose(q, np.round(q))  # multiples of one tooth per window
    err = c["wheel_speed_fl"][0][slow] - out[slow]
    assert err.min() >= 0 and err.max() < f.step_rad_s  # rounded down by under one step
    assert np.array_equal(out[~slow], c["wheel_speed_fl"][0][~slow])


def test_same_run_same_faults_in_any_batch():
    f = [Spike(channel="ay", size=1.0, rate_per_s=0.5), Dropout(channel="all", rate_per_s=0.1)]
    whole = apply_faults(T, channels(), f, SEEDS)
    one = apply_faults(T, {k: v[3:4] for k, v in channels().items()}, f, SEEDS[3:4])
    for n in SENSOR_NAMES:
        assert np.array_equal(whole[n][3:4], one[n], equal_nan=True)
    other = apply_faults(T, channels(), f, [s + 1 for s in SEEDS])
    assert not np.array_equal(whole["ay"], other["ay"], equal_nan=True)


def test_validation_names_the_field():
    with pytest.raises(ConfigError, match="max_samples"):
        Spike(channel="ay", size=1.0, min_samples=5, max_samples=2)
    with pytest.raises(ConfigError, match="size"):
        Spike(channel="ay")
    with pytest.raises(ConfigError, match="channel"):
        Offset(channel="throttle")
    with pytest.raises(ConfigError, match="rate_per_s"):
        Dropout(channel="ay", rate_per_s=-1.0)
    base = to_mapping(load_sensor_spec())
    base.pop("faults")
    with pytest.raises(ConfigError, match=r"faults\[0\]\.kind"):
        sensor_spec_from_mapping({**base, "faults": [{"kind": "gremlin"}]})
    with pytest.raises(ConfigError, match=r"faults\[1\]\.std"):
        sensor_spec_from_mapping({**base, "faults": [{"kind": "vx_wander"},
                                                     {"kind": "idle_vibration", "std": -1}]})


def test_faulty_spec_ships_every_kind_and_measure_applies_it():
    from vehicle.faults import FAULT_KINDS, fault_kind

    spec = load_sensor_spec("faulty")
    # driving_vibration is left out: it would swamp every faulty record's ay, and a new class
    # would redraw the shipped campaigns' records (their fault classes come from this spec);
    # the limit study puts it on one record of its own.
    assert {fault_kind(f) for f in spec.faults} == set(FAULT_KINDS) - {"driving_vibration"}
    # Without faults measure's output is the same arrays as before; with them it differs.
    vp = load_vehicle()
    t = np.arange(0, 20.001, 0.001)
    sig = {n: np.zeros((2, t.size)) for n in SENSOR_NAMES if n != "vx"}
    sig["gear"][:] = 1.0
    _, clean = measure(sig, t, dataclasses.replace(spec, faults=()), vp, [1, 2])
    _, dirty = measure(sig, t, spec, vp, [1, 2])
    assert np.isnan(dirty["ay"]).any() and not np.isnan(clean["ay"]).any()
    # At rest the idle vibration dominates ay: std near 4 m/s^2.
    assert np.nanstd(dirty["ay"]) == pytest.approx(4.0, rel=0.1)


def test_faulty_spec_round_trips_and_kinds_stay_apart():
    spec = load_sensor_spec("faulty")
    assert sensor_spec_from_mapping(to_mapping(spec)) == spec
    # Dropout and Stuck have the same fields: the kind keeps their mappings (cache keys) apart.
    a = to_mapping(Dropout(channel="ay"))
    b = to_mapping(Stuck(channel="ay"))
    assert a != b and a["kind"] == "dropout"
    with pytest.raises(ConfigError, match="kind"):
        Stuck(channel="ay", kind="dropout")


def test_an_event_rate_beyond_one_per_sample_is_refused_before_any_work():
    """Issue 21: rate_per_s = 1e9 tried to allocate 37 GiB of event times."""
    with pytest.raises(ConfigError, match=r"rate_per_s: expected >= 0 and <= 100.0 \[1/s\], "
                                          r"got 1000000000.0"):
        fault_from_mapping({"kind": "spike", "channel": "ay", "rate_per_s": 1e9, "size": 5.0})
