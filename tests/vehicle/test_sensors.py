"""Tests of the production-like sensor model (vehicle.sensors).

Statistical checks use tolerances derived from the sample count: for N independent normal
samples the relative standard error of the sample std is 1/sqrt(2 (N - 1)) and that of a mean is
sigma/sqrt(N); we allow 5 standard errors, so a correct model fails about once in 10^6 runs while
a wrong scale (a factor of 2, a missing term) fails every time. Seeds are fixed, so the tests are
deterministic anyway.
"""

from __future__ import annotations

import dataclasses
import math
import re
import string

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle.channels import SENSOR_NAMES, WHEEL_SPEED_NAMES
from vehicle.config import ConfigError, to_mapping
from vehicle.params import load_vehicle
from vehicle.sensors import (
    CHANNEL_SPEC_FIELDS,
    IDEAL_SIGNAL_NAMES,
    ChannelSpec,
    SensorSpec,
    available_sensor_specs,
    esp_vx_estimate,
    load_sensor_spec,
    measure,
    sensor_spec_from_mapping,
)

VP = load_vehicle()
DEFAULT = load_sensor_spec()
R = VP.wheel_radius_m
DT = 1e-3
OUT_DT = 1.0 / DEFAULT.output_rate_hz


def grid(duration_s: float, t0: float = 0.0) -> np.ndarray:
    return t0 + np.arange(int(round(duration_s / DT)) + 1) * DT


def constant_signals(n_runs: int, t: np.ndarray, **values: float) -> dict[str, np.ndarray]:
    """Ideal signals of a car driving straight at 20 m/s in 3rd gear, overridable per key."""
    base = {"steering_wheel_angle": 0.0, "throttle": 0.2, "engine_speed": 200.0, "gear": 3.0,
            "ax": 0.0, "ay": 0.0, "yaw_rate": 0.0}
    base.update({w: 20.0 / R for w in WHEEL_SPEED_NAMES})
    base.update(values)
    return {k: np.full((n_runs, t.size), float(v)) for k, v in base.items()}


def with_channel(spec: SensorSpec, name: str, **changes: float) -> SensorSpec:
    return dataclasses.replace(spec, **{name: dataclasses.replace(getattr(spec, name), **changes)})


def quiet_spec(**rates: float) -> SensorSpec:
    """The default spec with every error and delay removed (gear keeps its integer step)."""
    kw = {}
    for name in CHANNEL_SPEC_FIELDS:
        cs = getattr(DEFAULT, name)
        kw[name] = dataclasses.replace(cs, noise_std=0.0, offset_std=0.0, delay_s=0.0,
                                       resolution=1.0 if name == "gear" else 0.0,
                                       rate_hz=rates.get(name, cs.rate_hz))
    return dataclasses.replace(DEFAULT, **kw)


def kinematic_signals(
    t: np.ndarray,
    u: np.ndarray,
    r: np.ndarray | float = 0.0,
    vy: np.ndarray | float = 0.0,
    delta: np.ndarray | float = 0.0,
    throttle: float = 0.3,
    vehicle=VP,
) -> dict[str, np.ndarray]:
    """Ideal signals of a rigid car whose wheels roll freely (no longitudinal slip).

    ``u`` (m/s), ``r`` (rad/s), ``vy`` (m/s) and the road-wheel angle ``delta`` (rad) are arrays
    of shape (n_runs, n_t) or scalars. Each wheel's speed is its centre's velocity projected on
    its heading, divided by the radius; ax is the specific force du/dt - r vy.
    """
    u = np.atleast_2d(u).astype(float)
    shape = u.shape
    r, vy, delta = (np.broadcast_to(np.asarray(x, dtype=float), shape) for x in (r, vy, delta))
    hf, hr = vehicle.track_front_m / 2, vehicle.track_rear_m / 2
    w_front = vy + r * vehicle.cog_to_front_axle_m
    c, s = np.cos(delta), np.sin(delta)
    sig = {
        "wheel_speed_fl": ((u - r * hf) * c + w_front * s) / R,
        "wheel_speed_fr": ((u + r * hf) * c + w_front * s) / R,
        "wheel_speed_rl": (u - r * hr) / R,
        "wheel_speed_rr": (u + r * hr) / R,
        "yaw_rate": r.copy(),
        "ay": u * r,
        "ax": np.gradient(u, t, axis=1) - r * vy,
        "steering_wheel_angle": delta * vehicle.steering_ratio,
        "throttle": np.full(shape, throttle),
        "engine_speed": np.full(shape, 250.0),
        "gear": np.full(shape, 3.0),
    }
    return sig


def lag_band_error(est: np.ndarray, t_out: np.ndarray, t: np.ndarray, u: np.ndarray,
                   lag_max: float) -> np.ndarray:
    """Distance of ``est`` from the band of a MONOTONE truth ``u`` over [t_out - lag_max, t_out]."""
    now = np.array([np.interp(t_out, t, row) for row in u])
    then = np.array([np.interp(t_out - lag_max, t, row) for row in u])
    lo, hi = np.minimum(now, then), np.maximum(now, then)
    return np.maximum(0.0, np.maximum(est - hi, lo - est))


def vx_lag_max(spec: SensorSpec) -> float:
    """Worst-case age of the speed behind a vx output sample (see the module docstring)."""
    return spec.wheel_speed.delay_s + spec.vx.delay_s + 1.0 / spec.vx.rate_hz + DT


# ---------------------------------------------------------------------------------------------
# Spec loading
# ---------------------------------------------------------------------------------------------


def test_default_spec_has_the_design_figures():
    assert "default" in available_sensor_specs()
    s = DEFAULT
    assert s.name == "default" and s.output_rate_hz == 200.0
    deg = math.pi / 180
    assert s.yaw_rate.rate_hz == 100 and s.yaw_rate.noise_std == pytest.approx(0.16 * deg)
    assert s.yaw_rate.resolution == pytest.approx(0.01 * deg)
    for acc in (s.ax, s.ay):
        assert acc.rate_hz == 100 and acc.noise_std == pytest.approx(0.004 * 9.81)
        assert acc.resolution == pytest.approx(0.01)
    assert s.steering_wheel_angle.resolution == pytest.approx(0.1 * deg)
    assert s.wheel_speed.rate_hz == 50
    assert s.wheel_speed.resolution == pytest.approx(0.02 / 3.6 / 0.31)
    assert s.vx.rate_hz == 50 and s.vx.noise_std == 0 and s.vx.offset_std == 0
    for name in CHANNEL_SPEC_FIELDS:
        cs = getattr(s, name)
        assert 0.005 <= cs.delay_s <= 0.020, name


def test_load_from_path_uses_stem_and_names_bad_field(tmp_path):
    data = to_mapping(DEFAULT)
    del data["name"]
    good = tmp_path / "mycar.toml"
    good.write_text(_toml(data))
    assert load_sensor_spec(good) == dataclasses.replace(DEFAULT, name="mycar")
    data["yaw_rate"]["noise_std"] = -1.0
    bad = tmp_path / "bad.toml"
    bad.write_text(_toml(data))
    with pytest.raises(ConfigError, match=r"bad\.toml.*yaw_rate\.noise_std"):
        load_sensor_spec(bad)
    with pytest.raises(ConfigError, match="known specs: default"):
        load_sensor_spec("no_such_spec")


def _toml(data: dict) -> str:
    lines = [f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"'
             for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += [f"[{k}]"] + [f"{kk} = {vv!r}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


_NON_NEGATIVE = ("noise_std", "offset_std", "resolution", "delay_s")
_bad_non_negative = st.one_of(
    st.floats(max_value=-1e-12, allow_nan=False), st.just(math.nan), st.just(math.inf)
)


@settings(max_examples=60, deadline=None)
@given(channel=st.sampled_from(CHANNEL_SPEC_FIELDS), field=st.sampled_from(_NON_NEGATIVE),
       value=_bad_non_negative)
def test_negative_or_non_finite_values_raise_naming_the_field(channel, field, value):
    data = to_mapping(DEFAULT)
    data[channel][field] = value
    with pytest.raises(ConfigError, match=rf"^{channel}\.{field}: expected"):
        sensor_spec_from_mapping(data)


@settings(max_examples=40, deadline=None)
@given(channel=st.sampled_from(CHANNEL_SPEC_FIELDS),
       value=st.floats(max_value=0.0, allow_nan=False, allow_infinity=False))
def test_rate_not_positive_raises_naming_the_field(channel, value):
    data = to_mapping(DEFAULT)
    data[channel]["rate_hz"] = value
    with pytest.raises(ConfigError, match=rf"^{channel}\.rate_hz: expected > 0"):
        sensor_spec_from_mapping(data)
    data = to_mapping(DEFAULT)
    data["output_rate_hz"] = value
    with pytest.raises(ConfigError, match=r"^output_rate_hz: expected > 0"):
        sensor_spec_from_mapping(data)


@settings(max_examples=40, deadline=None)
@given(channel=st.sampled_from(CHANNEL_SPEC_FIELDS),
       field=st.sampled_from(("noise_std", "offset_std", "resolution")),
       factor=st.floats(1.0001, 1e6))
def test_an_implausible_sensor_error_is_refused_naming_the_limit(channel, field, factor):
    """A noise, offset or resolution beyond what a working sensor has (a yaw-rate noise of
    0.16 written in deg/s where rad/s is meant) is refused with the key, unit, range, value and
    why (issue 21); they were accepted with any size."""
    from vehicle.sensor_spec import CHANNEL_ERROR_LIMITS

    unit, limit, _ = CHANNEL_ERROR_LIMITS[channel]
    data = to_mapping(DEFAULT)
    data[channel][field] = limit * factor
    with pytest.raises(ConfigError, match=rf"^{channel}\.{field}: expected >= 0 and <= "
                                          rf"{limit} \[{re.escape(unit)}\], got .*the limit: "):
        sensor_spec_from_mapping(data)


def test_a_sensor_spec_in_degrees_names_the_slip_and_rates_are_bounded():
    data = to_mapping(DEFAULT)
    data["yaw_rate"]["noise_std"] = 0.9  # 0.9 deg/s, written for rad/s
    with pytest.raises(ConfigError, match=r"yaw_rate.noise_std: .*got 0.9; likely a unit slip "
                                          r"\(/ 57.3: degrees for radians"):
        sensor_spec_from_mapping(data)
    for key, path in (("rate_hz", "ay.rate_hz"), ("delay_s", "ay.delay_s")):
        data = to_mapping(DEFAULT)
        data["ay"][key] = 1e9  # 1e9 Hz would fill the memory before any work
        with pytest.raises(ConfigError, match=rf"^{path}: expected "):
            sensor_spec_from_mapping(data)
    data = to_mapping(DEFAULT)
    data["output_rate_hz"] = 1e9
    with pytest.raises(ConfigError, match=r"^output_rate_hz: expected > 0 and <= 10000"):
        sensor_spec_from_mapping(data)
    for name in available_sensor_specs():  # the shipped specs are plausible
        load_sensor_spec(name)


_KNOWN = set(CHANNEL_SPEC_FIELDS) | {"output_rate_hz", "name"} | {
    f.name for f in dataclasses.fields(ChannelSpec)}


@settings(max_examples=40, deadline=None)
@given(key=st.text(string.ascii_lowercase + "_", min_size=1, max_size=12).filter(
    lambda k: k not in _KNOWN), where=st.sampled_from((None, *CHANNEL_SPEC_FIELDS)))
def test_unknown_key_raises_naming_it(key, where):
    data = to_mapping(DEFAULT)
    table = data if where is None else data[where]
    table[key] = 1.0
    path = key if where is None else f"{where}.{key}"
    with pytest.raises(ConfigError, match=rf"^{path}: unknown key"):
        sensor_spec_from_mapping(data)


def test_missing_key_wrong_type_and_gear_rules():
    data = to_mapping(DEFAULT)
    del data["ay"]["delay_s"]
    with pytest.raises(ConfigError, match=r"^ay\.delay_s: missing required key"):
        sensor_spec_from_mapping(data)
    data = to_mapping(DEFAULT)
    data["ax"]["rate_hz"] = "fast"
    with pytest.raises(ConfigError, match=r"^ax\.rate_hz: expected a number"):
        sensor_spec_from_mapping(data)
    for field, value in (("noise_std", 0.1), ("offset_std", 0.1), ("resolution", 0.5)):
        data = to_mapping(DEFAULT)
        data["gear"][field] = value
        with pytest.raises(ConfigError, match=rf"^gear\.{field}:"):
            sensor_spec_from_mapping(data)
    # Direct construction is validated too (not only TOML).
    with pytest.raises(ConfigError, match=r"^noise_std: expected >= 0"):
        ChannelSpec(rate_hz=10.0, noise_std=-1.0, offset_std=0.0, resolution=0.0, delay_s=0.0)


# ---------------------------------------------------------------------------------------------
# Input validation
# ---------------------------------------------------------------------------------------------


def test_missing_signal_key_lists_the_expected_ones():
    t = grid(0.1)
    sig = constant_signals(2, t)
    del sig["yaw_rate"]
    with pytest.raises(ValueError, match="signals: missing yaw_rate; expected keys: ") as exc:
        measure(sig, t, DEFAULT, VP, [0, 1])
    for name in IDEAL_SIGNAL_NAMES:
        assert name in str(exc.value)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda s, t: (s | {"ay": s["ay"][:, :-1]}, t, [0, 1]), r"signals\['ay'\]: expected shape"),
        (lambda s, t: (s | {"ay": s["ay"][0]}, t, [0, 1]), r"signals\['ay'\]: expected shape"),
        (lambda s, t: (s | {"ay": s["ay"][:1]}, t, [0, 1]), r"signals\['ay'\]: expected shape"),
        (lambda s, t: (s, t[::-1], [0, 1]), "t: expected strictly increasing"),
        (lambda s, t: (s, t + 1e-4 * (np.arange(t.size) % 2), [0, 1]), "t: expected a uniform"),
        (lambda s, t: (s, t, [0]), r"seeds: expected one seed per run \(n_runs = 2\), got 1"),
        (lambda s, t: (s, t, [0, -3]), r"seeds\[1\]: expected a non-negative integer"),
        (lambda s, t: (s, 10 * t, [0, 1]), r"spec\.\w+rate_hz: .* above the input record"),
    ],
)
def test_bad_inputs_raise_naming_the_argument(mutate, match):
    t = grid(0.2)
    sig, tt, seeds = mutate(constant_signals(2, t), t)
    with pytest.raises(ValueError, match=match):
        measure(sig, tt, DEFAULT, VP, seeds)


def test_nan_and_channel_rate_above_record_rate():
    t = grid(0.2)
    sig = constant_signals(2, t)
    sig["engine_speed"][1, 57] = np.nan
    with pytest.raises(ValueError, match=r"signals\['engine_speed'\]: non-finite .* run 1"):
        measure(sig, t, DEFAULT, VP, [0, 1])
    fast = with_channel(DEFAULT, "yaw_rate", rate_hz=2000.0)
    with pytest.raises(ValueError, match=r"spec\.yaw_rate\.rate_hz: 2000.0 Hz is above"):
        measure(constant_signals(2, t), t, fast, VP, [0, 1])


# ---------------------------------------------------------------------------------------------
# The message model
# ---------------------------------------------------------------------------------------------


def test_output_grid_and_shapes():
    t = grid(1.0023, t0=5.0)
    t_out, ch = measure(constant_signals(3, t), t, DEFAULT, VP, [1, 2, 3])
    assert t_out[0] == 5.0
    np.testing.assert_allclose(np.diff(t_out), OUT_DT, rtol=1e-9)
    assert t_out[-1] <= t[-1] < t_out[-1] + OUT_DT
    assert list(ch) == list(SENSOR_NAMES)
    for v in ch.values():
        assert v.shape == (3, t_out.size) and v.dtype == np.float64 and np.isfinite(v).all()


@pytest.mark.parametrize(("name", "key"), [("yaw_rate", "yaw_rate"), ("ay", "ay"),
                                           ("wheel_speed", "wheel_speed_rr"),
                                           ("engine_speed", "engine_speed")])
def test_noise_std_on_constant_input(name, key):
    sigma = getattr(DEFAULT, name).noise_std
    spec = with_channel(quiet_spec(), name, noise_std=sigma)
    t = grid(10.0)
    n_runs = 20
    sig = constant_signals(n_runs, t)
    level = sig[key][0, 0]
    _, ch = measure(sig, t, spec, VP, list(range(n_runs)))
    err = ch[key] - level
    n_msg = n_runs * int(10.0 * spec.channel(key).rate_hz)
    tol = 5 / math.sqrt(2 * (n_msg - 1))
    assert abs(err.std() / sigma - 1) < tol
    assert abs(err.mean()) < 5 * sigma / math.sqrt(n_msg)
    # White per message: successive messages uncorrelated. One sample per message (the output
    # is a zero-order hold at a multiple of the message rate).
    per = int(round(DEFAULT.output_rate_hz / spec.channel(key).rate_hz))
    msgs = err[:, per::per]
    rho = np.mean(msgs[:, 1:] * msgs[:, :-1]) / np.mean(msgs**2)
    assert abs(rho) < 5 / math.sqrt(msgs.size)
    assert np.unique(msgs).size > 0.99 * msgs.size  # a fresh draw per message


def test_offsets_are_per_run_constants_with_the_spec_std():
    sigma = DEFAULT.yaw_rate.offset_std
    spec = with_channel(quiet_spec(), "yaw_rate", offset_std=sigma)
    t = grid(0.1)
    n_runs = 2000
    _, ch = measure(constant_signals(n_runs, t), t, spec, VP, list(range(n_runs)))
    y = ch["yaw_rate"]
    assert np.all(y == y[:, :1])  # constant over the record
    off = y[:, 0]
    assert abs(off.std() / sigma - 1) < 5 / math.sqrt(2 * (n_runs - 1))
    assert abs(off.mean()) < 5 * sigma / math.sqrt(n_runs)


def test_values_are_multiples_of_the_resolution():
    t = grid(2.0)
    n_runs = 4
    ramp = np.linspace(0.0, 1.0, t.size)
    sig = constant_signals(n_runs, t)
    for k in IDEAL_SIGNAL_NAMES:
        if k != "gear":
            sig[k] = sig[k] * (1 + 0.3 * ramp) + 0.37 * ramp
    sig["throttle"] = np.broadcast_to(ramp, (n_runs, t.size)).copy()
    sig["gear"][:, t > 1.0] = 4.0
    _, ch = measure(sig, t, DEFAULT, VP, list(range(n_runs)))
    for name in SENSOR_NAMES:
        step = DEFAULT.channel(name).resolution
        q = ch[name] / step
        assert np.max(np.abs(q - np.round(q))) < 1e-6, name
        assert np.unique(ch[name]).size > 1, name
    # Without quantization the same signals are not on the grid (the check above can fail).
    _, raw = measure(sig, t, with_channel(DEFAULT, "ay", resolution=0.0), VP, [0, 1, 2, 3])
    q = raw["ay"] / DEFAULT.ay.resolution
    assert np.max(np.abs(q - np.round(q))) > 0.1


def test_throttle_is_clipped_and_gear_stays_integer():
    t = grid(2.0)
    n_runs = 6
    sig = constant_signals(n_runs, t, throttle=1.0, gear=2.0)
    sig["throttle"][:3] = 0.0
    spec = with_channel(DEFAULT, "throttle", noise_std=0.05, offset_std=0.05)
    _, ch = measure(sig, t, spec, VP, list(range(n_runs)))
    thr = ch["throttle"]
    assert thr.min() == 0.0 and thr.max() == 1.0
    assert np.mean(thr[:3] == 0.0) > 0.2 and np.mean(thr[3:] == 1.0) > 0.2
    assert np.all(ch["gear"] == 2.0)


@pytest.mark.parametrize(("key", "field", "rate"), [
    ("steering_wheel_angle", "steering_wheel_angle", 100.0),
    ("steering_wheel_angle", "steering_wheel_angle", 200.0),
    ("wheel_speed_fl", "wheel_speed", 50.0),
    ("engine_speed", "engine_speed", 20.0),
    ("yaw_rate", "yaw_rate", 33.0),
])
def test_native_rate_is_the_rate_of_value_changes(key, field, rate):
    duration = 4.0
    t = grid(duration)
    sig = constant_signals(3, t)
    sig[key] = sig[key] + np.linspace(0.0, 4.0, t.size)  # a ramp: every message differs
    _, ch = measure(sig, t, quiet_spec(**{field: rate}), VP, [4, 5, 6])
    changes = np.count_nonzero(np.diff(ch[key], axis=1), axis=1) / duration
    np.testing.assert_allclose(changes, rate, atol=2 / duration)


@pytest.mark.parametrize("vx_rate", [25.0, 50.0])
def test_vx_message_rate(vx_rate):
    duration = 4.0
    t = grid(duration)
    u = np.broadcast_to(10.0 + 1.0 * t, (2, t.size))
    spec = quiet_spec(vx=vx_rate)
    _, ch = measure(kinematic_signals(t, u), t, spec, VP, [0, 1])
    changes = np.count_nonzero(np.diff(ch["vx"], axis=1), axis=1) / duration
    np.testing.assert_allclose(changes, vx_rate, atol=2 / duration)


@pytest.mark.parametrize("delay", [0.0, 0.005, 0.0125, 0.02])
@pytest.mark.parametrize(("key", "field"), [("ay", "ay"), ("yaw_rate", "yaw_rate"),
                                            ("wheel_speed_rl", "wheel_speed")])
def test_step_appears_after_the_delay(key, field, delay):
    t = grid(2.0)
    n_runs = 8
    sig = constant_signals(n_runs, t)
    t_step = 1.0
    sig[key] = np.where(t >= t_step, sig[key] + 1.0, sig[key])
    spec = with_channel(quiet_spec(), field, rate_hz=1000.0, delay_s=delay)
    t_out, ch = measure(sig, t, spec, VP, list(range(n_runs)))
    first = t_out[np.argmax(ch[key] > sig[key][0, 0] + 0.5, axis=1)]
    lag = first - t_step
    # The output can only show the step once a message sampled after it has arrived
    # (>= delay); it shows it at the next output instant after the next message (< one output
    # sample plus one message period later).
    assert np.all(lag >= delay - 1e-9)
    assert np.all(lag <= delay + OUT_DT + 1.0 / 1000.0 + 1e-9)


def test_default_delay_and_phase_bounds():
    t = grid(2.0)
    n_runs = 40
    sig = constant_signals(n_runs, t)
    sig["steering_wheel_angle"] = np.where(t >= 1.0, 1.0, 0.0) * np.ones((n_runs, 1))
    t_out, ch = measure(sig, t, DEFAULT, VP, list(range(n_runs)))
    lag = t_out[np.argmax(ch["steering_wheel_angle"] > 0.5, axis=1)] - 1.0
    cs = DEFAULT.steering_wheel_angle
    assert np.all(lag >= cs.delay_s - 1e-9)
    assert np.all(lag <= cs.delay_s + 1 / cs.rate_hz + OUT_DT + DT)
    assert np.unique(np.round(lag, 6)).size > 1  # the per-run phase varies the arrival


def test_first_message_value_is_held_before_it_arrives():
    t = grid(1.0)
    sig = constant_signals(2, t)
    sig["ay"] = np.broadcast_to(1.0 + t, (2, t.size)).copy()
    spec = with_channel(quiet_spec(), "ay", delay_s=0.02, rate_hz=100.0)
    t_out, ch = measure(sig, t, spec, VP, [0, 1])
    early = t_out <= 0.02  # no message can have arrived yet
    first = ch["ay"][:, ~early][:, 0]  # also at most the first message (next arrives >10 ms on)
    assert np.all(ch["ay"][:, early] == ch["ay"][:, :1])
    assert np.all(ch["ay"][:, 0] <= first) and np.all(ch["ay"][:, 0] < 1.01)


# ---------------------------------------------------------------------------------------------
# Reproducibility
# ---------------------------------------------------------------------------------------------


def _varied_batch(n_runs: int, t: np.ndarray) -> dict[str, np.ndarray]:
    u = 10.0 + np.arange(n_runs)[:, None] * 2.0 + 0.5 * t[None, :]
    return kinematic_signals(t, u, r=0.1, delta=0.02)


def test_same_seed_same_bits_different_seed_differs():
    t = grid(1.0)
    sig = _varied_batch(3, t)
    _, a = measure(sig, t, DEFAULT, VP, [7, 8, 9])
    _, b = measure(sig, t, DEFAULT, VP, [7, 8, 9])
    _, c = measure(sig, t, DEFAULT, VP, [7, 8, 10])
    for name in SENSOR_NAMES:
        np.testing.assert_array_equal(a[name], b[name])
        np.testing.assert_array_equal(a[name][:2], c[name][:2])
    for name in ("yaw_rate", "ax", "ay", "wheel_speed_fl", "engine_speed", "vx"):
        assert not np.array_equal(a[name][2], c[name][2]), name


def test_a_run_is_the_same_alone_in_a_batch_and_in_chunks():
    t = grid(1.0)
    n_runs = 5
    sig = _varied_batch(n_runs, t)
    seeds = [101, 5, 77, 3, 42]
    _, whole = measure(sig, t, DEFAULT, VP, seeds)
    _, alone = measure({k: v[3:4] for k, v in sig.items()}, t, DEFAULT, VP, [seeds[3]])
    _, head = measure({k: v[:2] for k, v in sig.items()}, t, DEFAULT, VP, seeds[:2])
    _, tail = measure({k: v[2:] for k, v in sig.items()}, t, DEFAULT, VP, seeds[2:])
    for name in SENSOR_NAMES:
        np.testing.assert_array_equal(alone[name][0], whole[name][3])
        np.testing.assert_array_equal(np.vstack([head[name], tail[name]]), whole[name])


def test_float32_input_is_accepted():
    t = grid(0.5)
    sig = {k: v.astype(np.float32) for k, v in constant_signals(2, t).items()}
    _, ch = measure(sig, t, DEFAULT, VP, [0, 1])
    assert all(v.dtype == np.float64 and np.isfinite(v).all() for v in ch.values())


# ---------------------------------------------------------------------------------------------
# ESP vx estimate
# ---------------------------------------------------------------------------------------------


def _rwd():
    return dataclasses.replace(VP, powertrain=dataclasses.replace(VP.powertrain,
                                                                  driven_axle="rear"))


def _cornering_state(u: np.ndarray, ay: float, alpha_f: float, alpha_r: float, vehicle=VP):
    """Steady-cornering yaw rate, vy and road-wheel angle for speed u with given slip angles."""
    r = ay / u
    vy = r * vehicle.cog_to_rear_axle_m + u * np.tan(alpha_r)
    delta = np.arctan((vy + r * vehicle.cog_to_front_axle_m) / u) - alpha_f
    return r, vy, delta


def test_corner_corrections_are_exact_for_free_rolling_kinematics():
    # Zero slip angles at the axle centres (parallel steer, large angles at 5 m/s): every
    # corrected corner equals the CoG speed, so both modes (axle mean, fastest wheel) do.
    u = np.array([[5.0], [12.0], [25.0]]) * np.ones((1, 2))  # three runs, two messages
    r, vy, delta = _cornering_state(u, ay=4.0, alpha_f=0.0, alpha_r=0.0)
    t = np.array([0.0, 0.02])
    sig = kinematic_signals(t, u, r, vy, delta)
    ws = np.stack([sig[w] for w in WHEEL_SPEED_NAMES])
    for ax, vehicle in ((0.5, VP), (-3.0, VP), (0.5, _rwd()), (-3.0, _rwd())):
        est = esp_vx_estimate(ws, sig["yaw_rate"], sig["steering_wheel_angle"],
                              np.full(u.shape, ax), np.zeros(u.shape), 1e-6, vehicle)
        np.testing.assert_allclose(est, u, rtol=1e-12)
    # ...while uncorrected the fastest wheel is off by about r * track / 2.
    assert np.all(ws.max(axis=0) * R - u > 0.5 * r * VP.track_front_m * 0.9)


def test_vx_straight_constant_and_accelerating():
    t = grid(6.0)
    n_runs = 12
    u = np.where(np.arange(n_runs)[:, None] < 6, 20.0, 10.0 + 2.0 * t[None, :])
    u = u * np.ones((1, t.size))
    t_out, ch = measure(kinematic_signals(t, u), t, DEFAULT, VP, list(range(n_runs)))
    keep = t_out > 0.1
    err = lag_band_error(ch["vx"], t_out, t, u, vx_lag_max(DEFAULT))[:, keep]
    # Noise: two wheels of 0.05 km/h (0.014 m/s) each, averaged: 0.01 m/s; 6 sigma = 0.06.
    assert err.max() < 0.06
    const = ch["vx"][:6, keep] - 20.0
    assert abs(const.mean()) < 0.005


@pytest.mark.parametrize("vehicle", [VP, _rwd()], ids=["fwd", "rwd"])
def test_vx_steady_cornering(vehicle):
    t = grid(4.0)
    n_runs = 8
    u = np.full((n_runs, t.size), 15.0)
    r, vy, delta = _cornering_state(u, ay=7.5, alpha_f=-0.03, alpha_r=-0.02, vehicle=vehicle)
    sig = kinematic_signals(t, u, r, vy, delta, vehicle=vehicle)
    t_out, ch = measure(sig, t, DEFAULT, vehicle, list(range(n_runs)))
    err = ch["vx"][:, t_out > 0.1] - 15.0
    # Not braking, so the non-driven axle's mean is used, in which the +-r t/2 terms cancel
    # (the braking test below is where the yaw-rate correction decides). FWD uses the rear
    # axle (exact); RWD the front axle, whose cos(delta) correction leaves about
    # vx * delta * |alpha_f| = 15 * 0.1 * 0.03 = 0.045 m/s: bound 0.06 + 0.05 for that.
    assert np.abs(err).max() < (0.06 if vehicle is VP else 0.11)


def test_vx_steady_cornering_while_braking_needs_the_yaw_rate_correction():
    t = grid(3.0)
    n_runs = 8
    u = np.broadcast_to(20.0 - 3.0 * t, (n_runs, t.size))
    r, vy, delta = _cornering_state(u, ay=6.0, alpha_f=-0.03, alpha_r=-0.02)
    sig = kinematic_signals(t, u, r, vy, delta, throttle=0.0)
    t_out, ch = measure(sig, t, DEFAULT, VP, list(range(n_runs)))
    keep = t_out > 0.1
    err = lag_band_error(ch["vx"], t_out, t, u, vx_lag_max(DEFAULT))[:, keep]
    assert err.max() < 0.08
    # Braking selects the fastest wheel: uncorrected it is the outer one, r * track / 2 fast
    # (0.23 m/s at 20 m/s, 0.5 m/s at 11 m/s): about three times the bound above.
    raw_fastest = np.max([sig[w] for w in WHEEL_SPEED_NAMES], axis=0) * R - u
    assert raw_fastest.min() > 0.23


@pytest.mark.parametrize("vehicle", [VP, _rwd()], ids=["fwd", "rwd"])
def test_vx_ignores_a_spinning_driven_wheel(vehicle):
    t = grid(4.0)
    n_runs = 6
    u = np.broadcast_to(10.0 + 2.0 * t, (n_runs, t.size))
    sig = kinematic_signals(t, u, throttle=0.8, vehicle=vehicle)
    spin = np.clip(t - 1.0, 0.0, 1.0) * 6.0  # up to 6 m/s of wheel slip from t = 1 s
    wheel = "wheel_speed_fl" if vehicle.powertrain.driven_axle == "front" else "wheel_speed_rl"
    sig[wheel] = sig[wheel] + spin / R
    t_out, ch = measure(sig, t, DEFAULT, vehicle, list(range(n_runs)))
    keep = t_out > 0.1
    err = lag_band_error(ch["vx"], t_out, t, u, vx_lag_max(DEFAULT))[:, keep]
    assert err.max() < 0.06
    naive = np.mean([ch[w] for w in WHEEL_SPEED_NAMES], axis=0) * R
    assert (naive - np.array([np.interp(t_out, t, row) for row in u])).max() > 1.0


def test_vx_slope_limit_holds_through_an_abs_dip():
    # Hard braking; for 0.3 s all four wheels run 30 % slow (incipient lock). The estimate may
    # fall at most (|ax| + margin) * 0.3 s = 0.6 m/s below the car's speed, not 7 m/s.
    t = grid(3.0)
    n_runs = 4
    u = np.broadcast_to(25.0 - 8.0 * t, (n_runs, t.size))
    sig = kinematic_signals(t, u, throttle=0.0)
    dip = np.where((t >= 1.0) & (t < 1.3), 0.7, 1.0)
    for w in WHEEL_SPEED_NAMES:
        sig[w] = sig[w] * dip
    t_out, ch = measure(sig, t, DEFAULT, VP, list(range(n_runs)))
    keep = t_out > 0.1
    err = lag_band_error(ch["vx"], t_out, t, u, vx_lag_max(DEFAULT))[:, keep]
    assert 0.3 < err.max() < 0.75
    # ...and it recovers once the wheels roll again.
    assert err[:, t_out[keep] > 1.5].max() < 0.06
    # Without the limit it would have followed the wheels down by 30 %.
    assert (np.mean([ch[w] for w in WHEEL_SPEED_NAMES], axis=0) * R).min() < 0.75 * 25
