"""check_estimator over our registered estimators (plug-ins: opt-in), and proof it can fail."""

import itertools
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import estimators
from estimators import Estimator, InvalidParameterError
from estimators.kinematic import KinematicIntegrator
from estimators.testing import ConformanceError, check_estimator, parametrize_with_checks
from estimators.validation import Interval, invalid_strategy

#: Set to 1 to run the conformance checks on installed third-party plug-ins as well.
PLUGIN_ENV = "ESTIMATORS_CHECK_PLUGINS"


@parametrize_with_checks([estimators.make(name) for name in estimators.ours()])
def test_our_estimators_conform(estimator, check):
    check(estimator)


@pytest.mark.skipif(os.environ.get(PLUGIN_ENV) != "1",
                    reason=f"installed plug-ins are checked only with {PLUGIN_ENV}=1")
@pytest.mark.parametrize("name", estimators.plugins() or ["(none installed)"])
def test_installed_plugin_conforms(name):
    if name not in estimators.plugins():
        pytest.skip("no third-party estimator installed")
    check_estimator(estimators.make(name))


@pytest.mark.parametrize("name", estimators.ours())
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_out_of_range_parameters_are_rejected_by_name(name, data):
    cls = estimators.get_class(name)
    constraints = cls._parameter_constraints
    param = data.draw(st.sampled_from(sorted(constraints)), label="parameter")
    bad = data.draw(invalid_strategy(constraints[param]), label="value")
    est = cls(**{param: bad})  # __init__ only stores
    with pytest.raises(InvalidParameterError, match=f"^{cls.__name__}: parameter '{param}' "):
        est.reset()


class _UsesTruth(KinematicIntegrator):
    required_channels = ("ay", "yaw_rate", "true_vy")


class _ChangesParams(KinematicIntegrator):
    def __init__(self, vy_initial: float = 0.0) -> None:
        self.vy_initial = float(vy_initial) + 1.0


class _BuildsInInit(KinematicIntegrator):
    def __init__(self, vy_initial: float = 0.0) -> None:
        self.vy_initial = vy_initial
        self.state_ = 0.0


class _PyKinematic(Estimator):
    """Kinematic integration as a plain-Python step (the base class's own step loop), for
    the broken variants below that change its ``_step``."""

    required_channels = ("ay", "yaw_rate", "vx")
    outputs = ("vy",)
    _parameter_constraints = {"vy_initial": Interval(None, None, closed="neither")}

    def __init__(self, vy_initial: float = 0.0) -> None:
        self.vy_initial = vy_initial

    def _reset(self):
        self.vy_ = float(self.vy_initial)
        self.held_ = [0.0, 0.0, 0.0]

    def _step(self, t, dt, z):
        ay, r, vx = self.held_
        if vx > 0.5:  # not integrated at rest
            self.vy_ += dt * (ay - r * vx)
        for i, v in enumerate(z):
            if v == v:
                self.held_[i] = v
        return (self.vy_,)


def test_the_plain_python_reference_conforms():
    check_estimator(_PyKinematic())


class _PassesNaN(_PyKinematic):
    def _step(self, t, dt, z):
        self.vy_ += dt * (z[0] - z[1] * z[2])
        return (self.vy_,)


class _DividesBySpeed(_PyKinematic):
    def _step(self, t, dt, z):
        (vy,) = super()._step(t, dt, z)
        return (vy + 0.0 * np.float64(self.held_[1]) / np.float64(self.held_[2]),)


_COUNTER = itertools.count()


class _Random(_PyKinematic):
    # Consistent within one object, different between two with the same parameters.
    def _reset(self):
        super()._reset()
        if not hasattr(self, "offset_"):
            self.offset_ = 1e-3 * next(_COUNTER)

    def _step(self, t, dt, z):
        (vy,) = super()._step(t, dt, z)
        return (vy + self.offset_,)


class _MutatesSample(Estimator):
    required_channels = ("ay",)

    def __init__(self) -> None:
        pass

    def step(self, sample):
        sample["ay"] = 0.0  # type: ignore[index]
        return super().step(sample)

    def _reset(self):
        pass

    def _step(self, t, dt, z):
        return (0.0,)


class _StepDiffersFromRun(KinematicIntegrator):
    def step(self, sample):
        out = super().step(sample)
        return {"vy": out["vy"] + 1.0}


class _NoReset(KinematicIntegrator):
    def _reset(self):
        if not hasattr(self, "vy_"):
            super()._reset()


class _Undeclared(KinematicIntegrator):
    def __init__(self, vy_initial: float = 0.0, gain: float = 1.0) -> None:
        self.vy_initial = vy_initial
        self.gain = gain


class _ConstraintForNoParameter(KinematicIntegrator):
    _parameter_constraints = {**KinematicIntegrator._parameter_constraints,
                              "gian": Interval(0, None)}


class _NeverValidates(KinematicIntegrator):
    def validate_params(self):
        pass


class _ValidatesInInit(KinematicIntegrator):
    def __init__(self, vy_initial: float = 0.0) -> None:
        self.vy_initial = vy_initial
        self.validate_params()


class _KeyErrorOnT(KinematicIntegrator):
    def step(self, sample):
        t = sample["t"]  # the old base class: a bare KeyError for a missing 't'
        return super().step({**sample, "t": t})


class _NaNWithoutReadings(_PyKinematic):
    # NaN until the first reading arrives (a stream that starts with nothing measured).
    def _reset(self):
        super()._reset()
        self.seen_ = False

    def _step(self, t, dt, z):
        (vy,) = super()._step(t, dt, z)
        self.seen_ = self.seen_ or any(v == v for v in z)
        return (vy if self.seen_ else math.nan,)


class _BadNis(_PyKinematic):
    tags = estimators.Tags(gives_nis=True)

    def _reset(self):
        super()._reset()
        self.nis_ = -1.0
        self.nis_dof_ = 1


class _IdentityNotJson(KinematicIntegrator):
    def identity(self):
        return {**super().identity(), "vehicle": object()}


class _InfoNotMapping(KinematicIntegrator):
    def info(self):
        return ["not", "a", "mapping"]


class _LooseRunAndStep(_StepDiffersFromRun):
    # States its own tolerance: 1.0 m/s apart is then within it.
    tags = estimators.Tags(run_matches_step_atol=1.5)


@pytest.mark.parametrize(
    ("broken", "check"),
    [
        (_UsesTruth(), "declarations"),
        (_ChangesParams(), "init_stores_params"),
        (_BuildsInInit(), "init_stores_params"),
        (_PassesNaN(), "missing_measurements"),
        (_DividesBySpeed(), "standstill"),
        (_Random(), "deterministic"),
        (_MutatesSample(), "inputs_not_mutated"),
        (_StepDiffersFromRun(), "run_equals_step_loop"),
        (_NoReset(), "run_equals_step_loop"),
        (_Undeclared(), "parameter_constraints"),
        (_ConstraintForNoParameter(), "parameter_constraints"),
        (_NeverValidates(), "parameter_constraints"),
        (_ValidatesInInit(), "parameter_constraints"),
        (_BadNis(), "hooks"),
        (_IdentityNotJson(), "hooks"),
        (_InfoNotMapping(), "hooks"),
        (_KeyErrorOnT(), "bad_sample"),
        (_NaNWithoutReadings(), "non_finite_input"),
    ],
    ids=lambda v: v if isinstance(v, str) else type(v).__name__,
)
def test_check_catches_broken_estimator(broken, check):
    with pytest.raises(ConformanceError, match=f"^{check}:"):
        check_estimator(broken)


def test_stated_tolerance_is_used_for_run_against_step():
    from estimators.testing import check_run_equals_step_loop

    check_run_equals_step_loop(_LooseRunAndStep())
    with pytest.raises(ConformanceError, match="^run_equals_step_loop:"):
        check_run_equals_step_loop(_StepDiffersFromRun())


def test_check_rejects_non_estimators():
    with pytest.raises(ConformanceError):
        check_estimator(object())  # type: ignore[arg-type]


def test_conformance_error_is_an_assertion():
    assert issubclass(ConformanceError, AssertionError)


class _Crashes(_PyKinematic):
    def _step(self, t, dt, z):
        raise KeyError("deep inside")


def test_check_estimator_names_an_unexpected_exception_inside_a_check():
    with pytest.raises(ConformanceError, match="^clone: raised KeyError"):
        check_estimator(_Crashes())


def test_parametrize_with_checks_gives_one_case_per_check():
    from estimators.testing import CHECKS

    mark = parametrize_with_checks([KinematicIntegrator(), KinematicIntegrator(1.0)])
    assert mark.args[0] == ("estimator", "check")
    cases = mark.args[1]
    assert len(cases) == 2 * len(CHECKS)
    assert cases[0].id == "KinematicIntegrator-declarations"
    assert [c.values[1] for c in cases[: len(CHECKS)]] == list(CHECKS)
