"""Linear Kalman filter on the single-track model with IMU-offset states, scheduled on vx.

The reference paper's "traditional method" (a linear single-track KF on steering angle, yaw
rate and ay), here with the two IMU-offset states, as the EKF with bias states and the linear
KF of public benchmarks have them. It is the baseline our nonlinear filters must beat.

Model: the Jacobian of the shared CasADi model (:meth:`estimators.model.SingleTrackModel.linear`)
at straight running (``vy = r = 0``, no steering) at the *estimated* speed, so the tyres are
linear (``F = K alpha``, no saturation) and the matrices follow ``vx``. It is discretised over
each sample interval exactly (matrix exponential of the augmented ``[[A, B], [0, 0]]``, by
scaling and squaring, in the CasADi graph); the speed state follows ``dvx/dt = ax``. The
scheduling speed enters the graph as an input, not through the state, so the filter is a
linear Kalman filter at every step (the EKF algebra on a model linear in the state is the KF's).

Everything else (gate, adaptive R, standstill, plausibility checks, divergence guard, noise
file and its tuning) is :class:`estimators.gaussian.GaussianFilter`'s, so the comparison with
the EKF and the UKF differs in the model only.
"""

from __future__ import annotations

import casadi as ca

from estimators.ekf import EKF
from estimators.gaussian import GaussianFilter
from estimators.model import N_U, N_X, Input, SingleTrackModel, State

#: Squarings of the scaled matrix exponential (``dt / 2^k`` keeps ``|A dt|`` below ~1e-2).
EXPM_SQUARINGS = 8
#: Taylor order of the scaled exponential.
EXPM_ORDER = 6


def expm_scaled(m: ca.SX) -> ca.SX:
    """``exp(m)`` of a small symbolic matrix by Taylor series, scaling and squaring."""
    n = m.shape[0]
    small = m / 2**EXPM_SQUARINGS
    term = ca.SX.eye(n)
    result = ca.SX.eye(n)
    for k in range(1, EXPM_ORDER + 1):
        term = term @ small / k
        result = result + term
    for _ in range(EXPM_SQUARINGS):
        result = result @ result
    return result


class LinearKF(GaussianFilter):
    """Linear single-track Kalman filter with IMU-offset states, scheduled on the estimated vx.

    Parameters: see :class:`estimators.gaussian.GaussianFilter`.
    """

    _kind = "linear_kf"
    _schedules_on_vx = True
    propagate = EKF.propagate  # exact for a model linear in the state

    def build_step(self, model: SingleTrackModel) -> ca.Function:
        return self.step_function(*self.linear_model(model))

    @staticmethod
    def linear_model(model: SingleTrackModel) -> tuple[ca.Function, ca.Function]:
        """The discrete linear model ``fd(x, u, dt)`` and output ``h(x, u)``.

        ``u`` = (road-wheel angle [rad], ax [m/s^2], scheduling speed [m/s]).
        """
        x = ca.SX.sym("x", N_X)
        u = ca.SX.sym("u", N_U + 1)  # road-wheel angle, ax, scheduling speed
        dt = ca.SX.sym("dt")
        speed = u[N_U]
        x0 = ca.SX.zeros(N_X)
        x0[State.VX] = speed
        a, b, c, d = model.linear(x0, ca.SX.zeros(N_U))
        lateral = [State.VY, State.YAW_RATE, State.YAW_RATE_BIAS, State.AY_BIAS]
        steer = int(Input.ROAD_WHEEL_ANGLE)
        a_lat = a[lateral, lateral]
        b_lat = b[lateral, steer]
        n = len(lateral)
        aug = ca.SX.zeros(n + 1, n + 1)
        aug[:n, :n] = a_lat * dt
        aug[:n, n] = b_lat * dt
        e = expm_scaled(aug)
        phi, gamma = e[:n, :n], e[:n, n]
        x_next = ca.SX.zeros(N_X)
        x_next[State.VX] = x[State.VX] + dt * u[Input.AX]
        x_next[lateral] = phi @ x[lateral] + gamma * u[steer]
        y = c @ x + d[:, steer] * u[steer]
        fd = ca.Function("lkf_fd", [x, u, dt], [x_next], ["x", "u", "dt"], ["x_next"])
        h = ca.Function("lkf_h", [x, u], [y], ["x", "u"], ["y"])
        return fd, h
