"""Extended Kalman filter on the single-track model."""

from __future__ import annotations

import casadi as ca

from estimators.gaussian import GaussianFilter


class EKF(GaussianFilter):
    """EKF: propagates the Gaussian through the model's Jacobians (``casadi.jacobian``).

    ``P- = F P F' + Q`` with ``F = d fd / dx``, and ``P_yy = H P- H'``, ``P_xy = P- H'`` with
    ``H = d h / dx`` at the prior. Parameters: see :class:`estimators.gaussian.GaussianFilter`.
    """

    _kind = "ekf"

    def propagate(self, fd, h, x, p, u_prev, u, dt, q):
        x_pr = fd(x, u_prev, dt)
        f_jac = ca.jacobian(x_pr, x)
        p_pr = f_jac @ p @ f_jac.T + ca.diag(q) * dt
        xs, us = ca.SX.sym("xs", x.shape[0]), ca.SX.sym("us", u.shape[0])
        y_sym = h(xs, us)
        h_and_jac = ca.Function("h_jac", [xs, us], [y_sym, ca.jacobian(y_sym, xs)])
        y_pred, h_jac = h_and_jac(x_pr, u)
        return x_pr, p_pr, y_pred, h_jac @ p_pr @ h_jac.T, p_pr @ h_jac.T
