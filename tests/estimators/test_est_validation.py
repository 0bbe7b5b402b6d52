"""Parameter constraints: the constraint objects, and the bugs of issue 13 item 3 rejected."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import estimators
from estimators.model import N_X
from estimators.params import SingleTrackParams, load_single_track
from estimators.validation import (
    AnyOf,
    Boolean,
    FileParameter,
    InstanceOf,
    Interval,
    InvalidParameterError,
    Nullable,
    Options,
    PathLike,
    SequenceOf,
    Tuple,
    UnknownParameterError,
)

CONSTRAINTS = [
    Interval(0, None, closed="neither"),
    Interval(0, None, closed="left"),
    Interval(0, 1.5, closed="right"),
    Interval(-3, 3, closed="both"),
    Interval(None, None, closed="neither"),
    Interval(1, None, type=int),
    Interval(0, 10, closed="neither", type=int),
    Options(("a", "b")),
    InstanceOf(str),
    PathLike(),
    Boolean(),
    Tuple(3, Interval(0, None, closed="neither")),
    Tuple(1, Interval(0, 1)),
    SequenceOf(InstanceOf(str)),
    Nullable(Tuple(2, Interval(0, None))),
    AnyOf(InstanceOf(str), SequenceOf(InstanceOf(str))),
    FileParameter("checkpoint"),
    FileParameter("vehicle", load=str, loaded=SingleTrackParams),
    Nullable(FileParameter("noise")),
]


@pytest.mark.parametrize("c", CONSTRAINTS, ids=repr)
def test_invalid_values_are_rejected_and_example_accepted(c):
    bad = c.invalid_values()
    assert bad, "every constraint must offer values it rejects"
    for v in bad:
        assert not c.is_satisfied_by(v), v
        with pytest.raises(InvalidParameterError):
            c.check("p", v)
    assert c.is_satisfied_by(c.example())


@pytest.mark.parametrize(
    ("c", "good", "bad"),
    [
        (Interval(0, None, closed="neither"), [1e-300, 2, 1e300, np.float32(0.5)],
         [0, 0.0, -1, math.nan, math.inf, True, "1", None]),
        (Interval(0, 1, closed="both"), [0, 1, 0.5], [-1e-12, 1 + 1e-12]),
        (Interval(0, 1, closed="left"), [0, 0.999], [1]),
        (Interval(0, 1, closed="right"), [1, 1e-9], [0]),
        (Interval(0, math.inf, closed="both"), [math.inf], [math.nan]),
        (Interval(1, None, type=int), [1, np.int64(7)], [0, 1.0, 2.5, True]),
        (Tuple(2, Interval(0, None, closed="neither")), [(1, 2), [0.1, 3.0], np.array([1., 2.])],
         [(0, 0.4), (1,), (1, 2, 3), "ab", np.ones((2, 1)), 1.0]),
        (Nullable(Tuple(3, Interval(0, None))), [None, (0, 0, 0)], [(-1, 1, 1)]),
        (Options(("a", "b")), ["a"], ["c", 1]),
        (Boolean(), [True, np.bool_(False)], [1, 0, "yes"]),
        (InstanceOf(int), [3], [True]),
    ],
    ids=lambda v: repr(v) if not isinstance(v, list) else "",
)
def test_constraint_semantics(c, good, bad):
    for v in good:
        assert c.is_satisfied_by(v), v
    for v in bad:
        assert not c.is_satisfied_by(v), v


def test_describe_reads_as_a_range():
    assert Interval(0, None, closed="neither").describe() == "a float in (0, inf)"
    assert Interval(1, None, type=int).describe() == "an int in [1, inf)"
    assert Interval(0, 1.5, closed="right").describe() == "a float in (0, 1.5]"
    assert (Nullable(Tuple(3, Interval(0, None))).describe()
            == "None or a sequence of 3 items, each a float in [0, inf)")


def test_message_names_owner_parameter_range_and_value():
    with pytest.raises(InvalidParameterError) as info:
        Interval(0, None, closed="neither").check("pole_factor", -2, "SlidingModeObserver")
    assert str(info.value) == ("SlidingModeObserver: parameter 'pole_factor' must be a float in "
                               "(0, inf), got -2")


def test_invalid_parameter_error_is_a_value_error():
    assert issubclass(InvalidParameterError, ValueError)
    assert issubclass(UnknownParameterError, InvalidParameterError)
    assert issubclass(UnknownParameterError, TypeError)


def test_a_file_parameter_accepts_what_the_old_constraints_did():
    # A vehicle parameter took AnyOf(PathLike(), InstanceOf(SingleTrackParams)) before.
    vehicle = estimators.get_class("ekf")._parameter_constraints["vehicle"]
    assert vehicle.kind == "vehicle"
    for v in ("sedan_d", Path("car.toml"), load_single_track("sedan_d")):
        assert vehicle.is_satisfied_by(v)
    for v in (None, 3, True, 1.5, object()):
        assert not vehicle.is_satisfied_by(v)
    assert vehicle.describe() == ("a vehicle file (a shipped name or a path) or a "
                                  "SingleTrackParams")
    with pytest.raises(ValueError, match="kind"):
        FileParameter("")
    with pytest.raises(ValueError, match="load or files"):
        FileParameter("x", load=str, files=lambda v: [v])


def test_bad_constraint_definitions_are_refused():
    with pytest.raises(ValueError):
        Interval(1, 0)
    with pytest.raises(ValueError):
        Interval(0, 1, closed="open")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        Tuple(0, Interval(0, 1))


# --- the bugs of issue 13, item 3: each now fails in reset() with the parameter named ------------
@pytest.mark.parametrize(
    ("name", "params", "bad"),
    [
        ("sliding_mode", {"pole_factor": -2}, "pole_factor"),
        ("sliding_mode", {"boundary_layer": (0, 0.4)}, "boundary_layer"),
        ("luenberger", {"pole_factor": 0.0}, "pole_factor"),
        ("ekf", {"initial_std": (1, 1)}, "initial_std"),
        # The right length (one density per model state), one of them negative.
        ("ekf", {"process_noise": (-1.0,) + (0.1,) * (N_X - 1)}, "process_noise"),
        ("ekf", {"measurement_std": (-0.01, 0.1, 0.1)}, "measurement_std"),
        ("ekf", {"max_abs_vy_m_s": -1}, "max_abs_vy_m_s"),
        ("ukf", {"kappa": -float(N_X)}, "kappa"),  # alpha^2 (n + kappa) = 0: no spread
        ("ukf", {"max_abs_vy_m_s": math.nan}, "max_abs_vy_m_s"),
        ("kinematic", {"vy_initial": math.inf}, "vy_initial"),
        ("lstm", {"seq_len": 0}, "seq_len"),
        ("lstm5", {"max_sideslip_deg": -5.0}, "max_sideslip_deg"),
    ],
)
def test_issue13_bad_values_fail_in_reset_naming_the_parameter(name, params, bad):
    est = estimators.make(name, **params)  # __init__ only stores
    assert est.get_params()[bad] is params[bad]
    with pytest.raises(InvalidParameterError, match=rf"^{type(est).__name__}: parameter "
                                                    rf"'{bad}' must be "):
        est.reset()


def test_run_validates_before_reading_the_stream():
    est = estimators.make("lstm", checkpoint=123)
    with pytest.raises(InvalidParameterError, match="'checkpoint'"):
        est.run(None)  # type: ignore[arg-type]


def test_fit_validates_first():
    est = estimators.make("lstm", checkpoint=None, max_epochs=0)
    with pytest.raises(InvalidParameterError, match="'max_epochs'"):
        est.fit([], [])


def test_make_with_unknown_keyword_lists_known_parameters():
    with pytest.raises(UnknownParameterError) as info:
        estimators.make("ekf", foo=1)
    msg = str(info.value)
    assert "foo" in msg
    for p in ("mu_nominal", "process_noise", "measurement_std", "initial_std"):
        assert p in msg
