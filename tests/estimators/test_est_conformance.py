"""check_estimator over every registered estimator, and proof that it can fail."""

import itertools
import math

import numpy as np
import pytest

import estimators
from estimators import Estimator
from estimators.kinematic import KinematicIntegrator
from estimators.testing import ConformanceError, check_estimator


@pytest.mark.parametrize("name", estimators.available())
def test_registered_estimator_conforms(name):
    check_estimator(estimators.make(name))


class _UsesTruth(KinematicIntegrator):
    required_channels = ("ay", "yaw_rate", "true_vy")


class _ChangesParams(KinematicIntegrator):
    def __init__(self, vy_initial: float = 0.0) -> None:
        self.vy_initial = float(vy_initial) + 1.0


class _BuildsInInit(KinematicIntegrator):
    def __init__(self, vy_initial: float = 0.0) -> None:
        self.vy_initial = vy_initial
        self.state_ = 0.0


class _PassesNaN(KinematicIntegrator):
    def _step(self, t, dt, z):
        self.vy_ += dt * (z[0] - z[1] * z[2])
        return (self.vy_,)


class _DividesBySpeed(KinematicIntegrator):
    def _step(self, t, dt, z):
        (vy,) = super()._step(t, dt, z)
        return (vy + 0.0 * np.float64(self.held_[1]) / np.float64(self.held_[2]),)


_COUNTER = itertools.count()


class _Random(KinematicIntegrator):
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
    ],
    ids=lambda v: v if isinstance(v, str) else type(v).__name__,
)
def test_check_catches_broken_estimator(broken, check):
    with pytest.raises(ConformanceError, match=f"^{check}:"):
        check_estimator(broken)


def test_check_rejects_non_estimators():
    with pytest.raises(ConformanceError):
        check_estimator(object())  # type: ignore[arg-type]


def test_conformance_error_is_an_assertion():
    assert issubclass(ConformanceError, AssertionError)
    assert math.isfinite(1.0)
