"""Public conformance check that every estimator, ours or a third party's, must pass.

>>> from estimators.testing import check_estimator
>>> check_estimator(MyEstimator())        # doctest: +SKIP

In a plug-in's test suite, one pytest case per (estimator, check)::

    from estimators.testing import parametrize_with_checks

    @parametrize_with_checks([MyEstimator()])
    def test_conforms(estimator, check):
        check(estimator)

:func:`check_estimator` runs each check in :data:`CHECKS` and raises :class:`ConformanceError`
(an ``AssertionError``) naming the first that fails (``"<check>: <why>"``; an unexpected
exception inside a check is reported the same way). The streams it uses are synthetic and
small (a few seconds at 200 Hz), generated here from a linear single-track model in plain
NumPy, so the check never needs the simulator.
"""

from __future__ import annotations

import copy
import json
import math
import pickle
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np
import pandas as pd

from estimators.base import OUTPUT_UNITS, Estimator, clone
from estimators.validation import InvalidParameterError
from vehicle.channels import SENSOR_NAMES, TRUTH_NAMES, WHEEL_SPEED_NAMES

SAMPLE_RATE_HZ = 200.0


class ConformanceError(AssertionError):
    """An estimator broke the interface contract; the message names the check."""


# --- synthetic streams -------------------------------------------------------------------------
def synthetic_stream(
    duration_s: float = 3.0,
    speed_m_s: float | np.ndarray = 15.0,
    steer_amplitude_rad: float = 0.6,
    seed: int = 0,
    with_truth: bool = False,
) -> pd.DataFrame:
    """A plausible stream of every sensor channel from a linear single-track model.

    Parameters
    ----------
    duration_s : float
        Length [s] at 200 Hz.
    speed_m_s : float or ndarray
        Longitudinal speed [m/s], constant or one value per sample.
    steer_amplitude_rad : float
        Amplitude of the 0.5 Hz sinusoidal steering-wheel angle [rad].
    seed : int
        Seed of the (small) sensor noise.
    with_truth : bool
        Also return the truth columns.
    """
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * SAMPLE_RATE_HZ))
    dt = 1.0 / SAMPLE_RATE_HZ
    t = np.arange(n) * dt
    vx = np.broadcast_to(np.asarray(speed_m_s, dtype=float), (n,)).copy()
    # D-class sedan numbers; linear axle stiffness [N/rad]. Any plausible car will do here.
    m, iz, lf, lr, cf, cr, ratio = 1530.0, 2300.0, 1.11, 1.67, 1.0e5, 1.1e5, 16.0
    swa = steer_amplitude_rad * np.sin(2 * np.pi * 0.5 * t)
    vy = np.zeros(n)
    r = np.zeros(n)
    ay = np.zeros(n)
    for k in range(n - 1):
        # The linear model is singular at standstill: tyre forces fade out below 1 m/s.
        u = max(vx[k], 1.0)
        fade = min(vx[k], 1.0)
        af = swa[k] / ratio - (vy[k] + lf * r[k]) / u
        ar = -(vy[k] - lr * r[k]) / u
        fyf, fyr = fade * cf * af, fade * cr * ar
        ay[k] = (fyf + fyr) / m
        vy[k + 1] = vy[k] + dt * (ay[k] - r[k] * vx[k])
        r[k + 1] = r[k] + dt * (lf * fyf - lr * fyr) / iz
    ay[-1] = ay[-2]
    ax = np.gradient(vx, dt)
    omega = vx / 0.31
    cols = {
        "t": t,
        "steering_wheel_angle": swa + 1e-3 * rng.standard_normal(n),
        "throttle": np.full(n, 0.2),
        "engine_speed": np.maximum(omega * 3.0, 80.0),
        "gear": np.where(vx > 0.1, 3.0, 0.0),
        **{w: np.where(vx > 0, omega + 0.01 * rng.standard_normal(n), 0.0)
           for w in WHEEL_SPEED_NAMES},
        "ax": ax + 0.02 * rng.standard_normal(n),
        "ay": ay + 0.05 * rng.standard_normal(n),
        "yaw_rate": r + 0.003 * rng.standard_normal(n),
        # The ESP reports exactly 0 at standstill: keep the zero the division-by-zero test needs.
        "vx": np.where(vx > 0, vx + 0.02 * rng.standard_normal(n), 0.0),
    }
    frame = pd.DataFrame(cols)[["t", *SENSOR_NAMES]]
    if with_truth:
        frame["true_vx"] = vx
        frame["true_vy"] = vy
        frame["true_yaw_rate"] = r
        frame["true_sideslip"] = np.arctan2(vy, vx)
        frame["true_roll"] = 0.0
        frame["mu"] = 1.0
    return frame


def _stopping_speed(n: int) -> np.ndarray:
    # Brakes from 5 m/s to exactly zero, with values down to 1e-12 m/s on the way.
    v = np.maximum(5.0 * (1.0 - np.arange(n) / (0.6 * n)), 0.0)
    v[int(0.6 * n) - 3 : int(0.6 * n)] = (1e-6, 1e-9, 1e-12)
    return v


# --- helpers -----------------------------------------------------------------------------------
def _fail(check: str, msg: str) -> None:
    raise ConformanceError(f"{check}: {msg}")


def _same(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    return a == b or (a != a and b != b)  # noqa: PLR0124 - NaN parameters compare equal


def _prepared(est: Estimator) -> Estimator:
    """A clone, fitted on a synthetic stream if the estimator needs fitting."""
    new = clone(est)
    if est.tags.needs_fit:
        train = synthetic_stream(duration_s=6.0, seed=11, with_truth=True)
        new.fit([train[["t", *SENSOR_NAMES]]], [train[["t", *TRUTH_NAMES]]])
    return new


def _sensors(stream: pd.DataFrame) -> pd.DataFrame:
    return stream[["t", *SENSOR_NAMES]]


def _step_loop(est: Estimator, stream: pd.DataFrame, drop: tuple[range, str] | None = None,
               diagnostics: bool = False):
    """The outputs of the ``step`` loop (with ``diagnostics`` and ``tags.gives_nis``, each
    step's NIS and its dof too: :meth:`Estimator.run_columns` after ``t``), rows: samples."""
    est.reset()
    rows = []
    for k, rec in enumerate(stream.to_dict("records")):
        if drop is not None and k in drop[0]:
            rec.pop(drop[1])
        out = est.step(rec)
        row = [out[name] for name in est.outputs]
        if diagnostics and est.tags.gives_nis:
            diag = est.diagnostics()
            row += [diag["nis"], diag["nis_dof"]]
        rows.append(row)
    return np.asarray(rows, dtype=float)


def _values(frame: pd.DataFrame, est: Estimator) -> np.ndarray:
    return frame[list(est.outputs)].to_numpy(dtype=float)


def _close_to_step(est: Estimator, ran: np.ndarray, looped: np.ndarray) -> bool:
    """``run`` against the ``step`` loop within the estimator's stated tolerance (its tags)."""
    return ran.shape == looped.shape and np.allclose(
        ran, looped, rtol=est.tags.run_matches_step_rtol, atol=est.tags.run_matches_step_atol,
        equal_nan=True)


# --- the checks --------------------------------------------------------------------------------
def check_declarations(est: Estimator) -> None:
    """Channels are sensor channels, outputs are known with ``vy`` first, tags match outputs."""
    name = "declarations"
    bad = [c for c in est.required_channels if c not in SENSOR_NAMES]
    if bad:
        _fail(name, f"required_channels {bad} are not sensor channels (truth never reaches step)")
    if not est.outputs or est.outputs[0] != "vy":
        _fail(name, f"outputs must start with 'vy', got {est.outputs!r}")
    unknown = [o for o in est.outputs if o not in OUTPUT_UNITS]
    if unknown:
        _fail(name, f"unknown outputs {unknown}; known: {sorted(OUTPUT_UNITS)}")
    if est.tags.gives_covariance != ("vy_var" in est.outputs):
        _fail(name, "tags.gives_covariance must equal ('vy_var' in outputs)")


def check_init_stores_params(est: Estimator) -> None:
    """``__init__`` stores its arguments unchanged and creates no ``_`` state."""
    name = "init_stores_params"
    params = est.get_params()
    new = type(est)(**params)
    for key, value in params.items():
        if getattr(new, key) is not value and not _same(getattr(new, key), value):
            _fail(name, f"__init__ changed parameter {key!r}: {value!r} -> {getattr(new, key)!r}")
    learned = [k for k in vars(new) if k.endswith("_") and not k.startswith("__")]
    if learned:
        _fail(name, f"__init__ created learned state {learned}; do that in fit/reset")
    if set(vars(new)) - set(params):
        _fail(name, f"__init__ stored non-parameters {sorted(set(vars(new)) - set(params))}")


def check_clone(est: Estimator) -> None:
    """A clone has equal parameters, and running does not change the parameters."""
    name = "clone"
    params = est.get_params()
    twin = clone(est)
    for key, value in twin.get_params().items():
        if not _same(value, params[key]):
            _fail(name, f"clone differs in parameter {key!r}")
    ready = _prepared(est)
    before = copy.deepcopy(ready.get_params())
    ready.run(_sensors(synthetic_stream(duration_s=0.5)))
    for key, value in ready.get_params().items():
        if not _same(value, before[key]):
            _fail(name, f"fit/run changed parameter {key!r}")


def check_run_equals_step_loop(est: Estimator) -> None:
    """``run`` equals the ``step`` loop to rounding, and a second ``run`` repeats the first."""
    name = "run_equals_step_loop"
    stream = _sensors(synthetic_stream())
    ready = _prepared(est)
    ran = ready.run(stream)[ready.run_columns()[1:]].to_numpy(dtype=float)
    looped = _step_loop(ready, stream, diagnostics=True)
    if not _close_to_step(ready, ran, looped):
        diff = np.nanmax(np.abs(ran - looped)) if ran.shape == looped.shape else math.nan
        _fail(name, f"run and step loop differ by {diff:.3g} (tolerance: atol "
                    f"{ready.tags.run_matches_step_atol:g}, rtol "
                    f"{ready.tags.run_matches_step_rtol:g} from tags)")
    again = ready.run(stream)[ready.run_columns()[1:]].to_numpy(dtype=float)
    if not np.array_equal(ran, again, equal_nan=True):
        _fail(name, "a second run on the same object differs (reset does not reset)")


def check_deterministic(est: Estimator) -> None:
    """Two clones with the same parameters (and seed) give identical output."""
    name = "deterministic"
    stream = _sensors(synthetic_stream(seed=3))
    a = _values(_prepared(est).run(stream), est)
    b = _values(_prepared(est).run(stream), est)
    if not np.array_equal(a, b, equal_nan=True):
        _fail(name, "same parameters, same stream, different output")


def check_output_frame(est: Estimator) -> None:
    """``run`` returns ``t``, the outputs (and the NIS columns of an estimator with
    ``tags.gives_nis``), all finite on a nominal stream."""
    name = "output_frame"
    stream = _sensors(synthetic_stream())
    out = _prepared(est).run(stream)
    if list(out.columns) != est.run_columns() or len(out) != len(stream):
        _fail(name, f"expected columns {est.run_columns()} x {len(stream)} rows, got "
                    f"{list(out.columns)} x {len(out)}")
    if not np.array_equal(out["t"].to_numpy(), stream["t"].to_numpy()):
        _fail(name, "output time stamps differ from the stream's")
    vals = _values(out, est)
    if not np.all(np.isfinite(vals)):
        _fail(name, "non-finite output on a nominal stream")
    if "vy_var" in est.outputs and np.any(out["vy_var"].to_numpy() < 0):
        _fail(name, "negative vy_var")


def check_inputs_not_mutated(est: Estimator) -> None:
    """Neither ``run`` nor ``step`` changes the stream or the sample given to it."""
    name = "inputs_not_mutated"
    stream = _sensors(synthetic_stream(duration_s=1.0))
    stream.iloc[50, 1:] = np.nan
    before = stream.copy(deep=True)
    ready = _prepared(est)
    ready.run(stream)
    if not stream.equals(before):
        _fail(name, "run() mutated its input stream")
    ready.reset()
    for rec in stream.to_dict("records")[:60]:
        kept = dict(rec)
        ready.step(rec)
        if rec.keys() != kept.keys() or any(not _same(rec[k], kept[k]) for k in rec):
            _fail(name, "step() mutated its input sample")


def check_truth_not_used(est: Estimator) -> None:
    """Truth and ``run_id`` columns in the stream do not change the estimate."""
    name = "truth_not_used"
    full = synthetic_stream(with_truth=True)
    ready = _prepared(est)
    plain = _values(ready.run(_sensors(full)), ready)
    rng = np.random.default_rng(5)
    noisy = full.copy()
    for col in TRUTH_NAMES:
        noisy[col] = rng.standard_normal(len(noisy)) * 10
    noisy["run_id"] = 7
    with_truth = _values(ready.run(noisy), ready)
    if not np.array_equal(plain, with_truth, equal_nan=True):
        _fail(name, "the estimate depends on truth columns")


def check_standstill(est: Estimator) -> None:
    """Standing still and braking to |vx| -> 0 give finite estimates (no division by zero)."""
    name = "standstill"
    n = 400
    ready = _prepared(est)
    for label, speed in (("standstill", np.zeros(n)), ("stopping", _stopping_speed(n))):
        stream = _sensors(synthetic_stream(duration_s=n / SAMPLE_RATE_HZ, speed_m_s=speed,
                                           steer_amplitude_rad=0.3))
        with np.errstate(all="raise"):
            try:
                vals = _values(ready.run(stream), ready)
            except (FloatingPointError, ZeroDivisionError) as exc:
                _fail(name, f"{label}: {type(exc).__name__}: {exc}")
        if not np.all(np.isfinite(vals)):
            _fail(name, f"{label}: non-finite estimate")
        if label == "standstill" and np.max(np.abs(vals[:, 0])) > 1.0:
            _fail(name, f"standstill: |vy| reached {np.max(np.abs(vals[:, 0])):.3g} m/s")


def check_missing_measurements(est: Estimator) -> None:
    """NaN, Inf and a dropped key are all "no measurement": finite, and the same estimate."""
    name = "missing_measurements"
    stream = _sensors(synthetic_stream(duration_s=1.5))
    rows = range(100, 130)
    ready = _prepared(est)
    for channel in est.required_channels:
        with_nan = stream.copy()
        with_nan.loc[with_nan.index[rows], channel] = np.nan
        with_inf = stream.copy()
        with_inf.loc[with_inf.index[rows], channel] = np.inf
        a = _values(ready.run(with_nan), ready)
        if not np.all(np.isfinite(a)):
            _fail(name, f"NaN in {channel!r} passed on into the estimate")
        b = _values(ready.run(with_inf), ready)
        if not np.array_equal(a, b):
            _fail(name, f"Inf in {channel!r} is not treated as no measurement")
        c = _step_loop(ready, stream, drop=(rows, channel))
        if not _close_to_step(ready, a, c):
            _fail(name, f"a dropped {channel!r} key differs from NaN")
    all_nan = stream.copy()
    all_nan.iloc[rows.start : rows.stop, 1:] = np.nan
    if not np.all(np.isfinite(_values(ready.run(all_nan), ready))):
        _fail(name, "a sample without any channel gave a non-finite estimate")


def check_bad_input(est: Estimator) -> None:
    """Wrong type, unknown column, missing channel, bad time stamps: clear errors."""
    name = "bad_input"
    stream = _sensors(synthetic_stream(duration_s=0.2))
    ready = _prepared(est)
    cases: list[tuple[str, object, type[Exception]]] = [
        ("an ndarray", stream.to_numpy(), TypeError),
        ("an unknown column", stream.assign(not_a_channel=1.0), ValueError),
        ("non-increasing t", stream.assign(t=stream["t"].to_numpy()[::-1]), ValueError),
        ("NaN in t", stream.assign(t=np.where(np.arange(len(stream)) == 3, np.nan,
                                              stream["t"])), ValueError),
    ]
    if est.required_channels:
        cases.append(("a missing channel", stream.drop(columns=[est.required_channels[0]]),
                      ValueError))
    for label, bad, exc_type in cases:
        try:
            ready.run(bad)  # type: ignore[arg-type]
        except exc_type:
            continue
        except Exception as exc:  # noqa: BLE001 - report what it raised instead
            _fail(name, f"{label}: expected {exc_type.__name__}, got {type(exc).__name__}")
        _fail(name, f"{label}: accepted without an error")


def check_pickle(est: Estimator) -> None:
    """Pickling round-trips a fresh estimator and one in the middle of a stream."""
    name = "pickle"
    fresh = pickle.loads(pickle.dumps(est))
    if type(fresh) is not type(est):
        _fail(name, "unpickled object has another type")
    stream = _sensors(synthetic_stream(duration_s=1.0))
    records = stream.to_dict("records")
    ready = _prepared(est)
    ready.reset()
    for rec in records[:100]:
        ready.step(rec)
    twin = pickle.loads(pickle.dumps(ready))
    a = [list(ready.step(r).values()) for r in records[100:]]
    b = [list(twin.step(r).values()) for r in records[100:]]
    if not np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True):
        _fail(name, "an estimator unpickled mid-stream continues differently")


def check_parameter_constraints(est: Estimator) -> None:
    """Every parameter has a constraint; defaults pass; each constraint's invalid values fail
    in ``reset`` (not in ``__init__``) with an ``InvalidParameterError`` naming the parameter."""
    name = "parameter_constraints"
    params = est.get_params()
    constraints = type(est)._parameter_constraints
    undeclared = sorted(set(params) - set(constraints))
    if undeclared:
        _fail(name, f"parameter(s) {undeclared} have no constraint in _parameter_constraints")
    extra = sorted(set(constraints) - set(params))
    if extra:
        _fail(name, f"_parameter_constraints names {extra}, which are not parameters")
    try:
        est.validate_params()
    except InvalidParameterError as exc:
        _fail(name, f"the given parameters are rejected: {exc}")
    for param, constraint in constraints.items():
        for bad in constraint.invalid_values():
            label = f"{param}={bad!r}"
            try:
                new = type(est)(**{**params, param: bad})
            except Exception as exc:  # noqa: BLE001 - report what it raised instead
                _fail(name, f"{label}: __init__ raised {type(exc).__name__} (it must only "
                            "store; validate in reset)")
            try:
                new.reset()
            except InvalidParameterError as exc:
                msg = str(exc)
                if f"'{param}'" not in msg or "\n" in msg:
                    _fail(name, f"{label}: the error must name '{param}' on one line, got "
                                f"{msg!r}")
                continue
            except Exception as exc:  # noqa: BLE001
                _fail(name, f"{label}: reset raised {type(exc).__name__}: {exc} instead of "
                            "InvalidParameterError")
            _fail(name, f"{label}: accepted by reset()")


def check_hooks(est: Estimator) -> None:
    """``info()`` and ``identity()`` are JSON-able mappings, ``parameter_count()`` an int >= 0 or
    None, and with ``tags.gives_nis`` the ``diagnostics()`` after each step hold a finite
    NIS >= 0 and its dof."""
    name = "hooks"
    ready = _prepared(est)
    ready.reset()
    for hook in ("info", "identity"):
        value = getattr(ready, hook)()
        if not isinstance(value, Mapping):
            _fail(name, f"{hook}() must return a mapping, got {type(value).__name__}")
        try:
            json.dumps(dict(value))
        except (TypeError, ValueError) as exc:
            _fail(name, f"{hook}() is not JSON-able: {exc}")
    count = ready.parameter_count()
    if count is not None and not (isinstance(count, int) and not isinstance(count, bool)
                                  and count >= 0):
        _fail(name, f"parameter_count() must be an int >= 0 or None, got {count!r}")
    if not est.tags.gives_nis:
        return
    stream = _sensors(synthetic_stream(duration_s=0.5))
    stream.iloc[20:30, 1:] = np.nan
    for rec in stream.to_dict("records"):
        ready.step(rec)
        diag = ready.diagnostics()
        nis, dof = diag.get("nis", math.nan), diag.get("nis_dof", math.nan)
        if not (math.isfinite(nis) and nis >= 0):
            _fail(name, f"tags.gives_nis but diagnostics()['nis'] = {nis!r} at t={rec['t']:g}")
        if not (dof == int(dof) and 0 <= dof <= len(est.required_channels)):
            _fail(name, f"diagnostics()['nis_dof'] = {dof!r} at t={rec['t']:g}")


def check_non_finite_input(est: Estimator) -> None:
    """No NaN or Inf out for NaN, +-Inf or missing input: whole streams without any valid
    reading, and random drop-outs in every channel."""
    name = "non_finite_input"
    stream = _sensors(synthetic_stream(duration_s=1.0, seed=9))
    ready = _prepared(est)
    rng = np.random.default_rng(9)
    dropout = stream.copy()
    cols = list(stream.columns[1:])
    mask = rng.random((len(stream), len(cols))) < 0.3
    dropout[cols] = dropout[cols].mask(mask)
    cases = {"every channel NaN": stream.assign(**dict.fromkeys(cols, np.nan)),
             "every channel +Inf": stream.assign(**dict.fromkeys(cols, np.inf)),
             "every channel -Inf": stream.assign(**dict.fromkeys(cols, -np.inf)),
             "30 % random drop-outs": dropout}
    for label, case in cases.items():
        vals = _values(ready.run(case), ready)
        if not np.all(np.isfinite(vals)):
            _fail(name, f"{label}: non-finite estimate from run()")
    ready.reset()
    for tk in stream["t"].to_numpy()[:50].tolist():
        out = ready.step({"t": tk})
        if not all(math.isfinite(v) for v in out.values()):
            _fail(name, "a sample with only 't' gave a non-finite estimate from step()")


def check_bad_sample(est: Estimator) -> None:
    """``step`` on a sample that is not a mapping, lacks ``t`` or has a bad ``t``: a one-line
    ``TypeError``/``ValueError`` that says what is wrong (not a KeyError from deep inside)."""
    name = "bad_sample"
    ready = _prepared(est)
    cases: list[tuple[str, Any, str]] = [
        ("a list", [0.0, 1.0], "mapping"),
        ("None", None, "mapping"),
        ("a sample without 't'", {c: 0.0 for c in est.required_channels}, "'t'"),
        ("t=None", {"t": None}, "'t'"),
        ("t='abc'", {"t": "abc"}, "'t'"),
        ("t=NaN", {"t": math.nan}, "t"),
    ]
    for label, sample, word in cases:
        ready.reset()
        try:
            ready.step(sample)
        except (TypeError, ValueError) as exc:
            msg = str(exc)
            if isinstance(exc, KeyError) or word not in msg or "\n" in msg:
                _fail(name, f"{label}: unclear error {type(exc).__name__}: {msg!r}")
            continue
        except Exception as exc:  # noqa: BLE001 - report what it raised instead
            _fail(name, f"{label}: {type(exc).__name__}: {exc} instead of a clear error")
        _fail(name, f"{label}: accepted without an error")


#: Every check, in the order :func:`check_estimator` runs them.
CHECKS: tuple[Callable[[Estimator], None], ...] = (
    check_declarations,
    check_init_stores_params,
    check_clone,
    check_parameter_constraints,
    check_hooks,
    check_run_equals_step_loop,
    check_deterministic,
    check_output_frame,
    check_inputs_not_mutated,
    check_truth_not_used,
    check_standstill,
    check_missing_measurements,
    check_bad_input,
    check_bad_sample,
    check_non_finite_input,
    check_pickle,
)


def _check_name(check: Callable[[Estimator], None]) -> str:
    return check.__name__.removeprefix("check_")


def check_estimator(est: Estimator) -> None:
    """Run every conformance check on ``est``.

    Parameters
    ----------
    est : Estimator
        An unfitted instance; it is cloned, never changed.

    Raises
    ------
    ConformanceError
        Naming the first check that failed and why.
    """
    if not isinstance(est, Estimator):
        raise ConformanceError(f"not an estimators.Estimator: {type(est).__name__}")
    for check in CHECKS:
        try:
            check(est)
        except ConformanceError:
            raise
        except Exception as exc:
            raise ConformanceError(f"{_check_name(check)}: raised {type(exc).__name__}: "
                                   f"{exc}") from exc


def parametrize_with_checks(estimators: Iterable[Estimator]):
    """A pytest decorator with one case per (estimator, check), ids ``Class-check``.

    Parameters
    ----------
    estimators : iterable of Estimator
        Unfitted instances (cloned by each check, never changed).

    Returns
    -------
    pytest.MarkDecorator
        Parametrizes the arguments ``estimator`` and ``check``; the test calls
        ``check(estimator)``.
    """
    import pytest

    cases = []
    for est in estimators:
        for check in CHECKS:
            cases.append(pytest.param(est, check,
                                      id=f"{type(est).__name__}-{_check_name(check)}"))
    return pytest.mark.parametrize(("estimator", "check"), cases)


__all__ = ["CHECKS", "ConformanceError", "check_estimator", "parametrize_with_checks",
           "synthetic_stream", *[c.__name__ for c in CHECKS]]
