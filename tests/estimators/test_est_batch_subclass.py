"""A subclass that changes the Python step must not get the compiled run of its parent.

The compiled batch ``run`` mirrors the step logic of the class it was written for; a user's
subclass that redefines that logic would silently get the parent's numbers from ``run`` while
``step`` gives its own. It must take the step loop instead (run == step loop, the interface's
promise).
"""

from __future__ import annotations

import numpy as np
import pytest

from estimators.base import compiled_run_applies
from estimators.ekf import EKF
from estimators.kinematic import KinematicIntegrator
from estimators.luenberger import LuenbergerObserver
from estimators.sliding_mode import SlidingModeObserver
from tests.estimators.batch_streams import everything, step_loop


class _DampedEKF(EKF):
    """Halves the EKF's vy output: a different step."""

    def _outputs(self, w):
        vy, *rest = super()._outputs(w)
        return (0.5 * vy, *rest)


class _ScaledLuenberger(LuenbergerObserver):
    """A weaker output injection: a different correction."""

    def correction(self, e):
        return 0.5 * super().correction(e)


class _ParamsOnlyEKF(EKF):
    """Changes nothing of the step (a user's preset): keeps the compiled run."""


@pytest.mark.parametrize("cls", [_DampedEKF, _ScaledLuenberger])
def test_a_subclass_with_its_own_step_gets_the_step_loop(cls):
    stream = everything(seed=1)  # rest, launch, driving, a stop
    est = cls()
    assert not compiled_run_applies(est)
    np.testing.assert_allclose(est.run(stream)["vy"].to_numpy(), step_loop(cls(), stream)[:, 0],
                               rtol=0, atol=1e-12)
    # The parent's compiled run differs: the subclass really changed the numbers.
    parent = cls.__mro__[1]()
    assert np.nanmax(np.abs(parent.run(stream)["vy"].to_numpy()
                            - est.run(stream)["vy"].to_numpy())) > 1e-6


def test_the_shipped_classes_and_a_params_only_subclass_keep_the_compiled_run():
    assert compiled_run_applies(EKF())
    assert compiled_run_applies(_ParamsOnlyEKF())
    assert compiled_run_applies(LuenbergerObserver())
    assert compiled_run_applies(SlidingModeObserver())
    assert compiled_run_applies(KinematicIntegrator())
    est = EKF()
    est.run(everything(seed=1).iloc[:500])
    assert hasattr(est, "run_diagnostics_")
