"""Unscented Kalman filter on the single-track model."""

from __future__ import annotations

from pathlib import Path

import casadi as ca

from estimators.gaussian import GaussianFilter
from estimators.model import DEFAULT_VEHICLE, N_X
from estimators.noise import FilterNoise
from estimators.params import SingleTrackParams
from estimators.validation import Interval


def cholesky_lower(p) -> ca.SX:
    """Symbolic lower Cholesky factor ``L L' = p`` of a small matrix (explicit loops).

    The pivots are floored at 1e-300 so a semi-definite ``p`` gives a finite factor; the
    divergence guard catches a covariance that really lost definiteness.
    """
    n = p.shape[0]
    lo = ca.SX.zeros(n, n)
    for j in range(n):
        s = p[j, j] - sum((lo[j, k] ** 2 for k in range(j)), ca.SX(0))
        lo[j, j] = ca.sqrt(ca.fmax(s, 1e-300))
        for i in range(j + 1, n):
            s = p[i, j] - sum((lo[i, k] * lo[j, k] for k in range(j)), ca.SX(0))
            lo[i, j] = s / lo[j, j]
    return lo


class UKF(GaussianFilter):
    """UKF: propagates the Gaussian through the model with scaled sigma points.

    Sigma points and weights are van der Merwe's (``filterpy.kalman.MerweScaledSigmaPoints``,
    same order and weights). Unlike filterpy's ``UnscentedKalmanFilter``, which evaluates the
    measurement model on the propagated sigma points (their spread lacks Q), the points are
    redrawn from the prior: on a linear model this UKF is then exactly the Kalman filter.
    Other parameters: see :class:`estimators.gaussian.GaussianFilter`.

    Parameters
    ----------
    alpha, beta, kappa : float
        Sigma-point spread, prior-knowledge and secondary scaling parameters. ``alpha = 1``,
        ``kappa = 0`` give a zero weight on the central point for the mean and all-positive
        covariance weights (``beta = 2``), which keeps the covariance positive definite.
    """

    _kind = "ukf"
    _parameter_constraints = {
        **GaussianFilter._parameter_constraints,
        "alpha": Interval(0, 1, closed="right"),
        "beta": Interval(0, 10, closed="both"),  # 2 is optimal for Gaussians
        # The sigma-point spread alpha^2 (n + kappa) must be > 0 (n = 5 states).
        "kappa": Interval(-N_X, 100, closed="right"),
    }

    def __init__(
        self,
        vehicle: str | Path | SingleTrackParams = DEFAULT_VEHICLE,
        mu_nominal: float = 1.0,
        noise: str | Path | FilterNoise | None = None,
        process_noise: tuple[float, float, float, float, float] | None = None,
        measurement_std: tuple[float, float, float] | None = None,
        initial_std: tuple[float, float, float] = (1.0, 1.0, 0.1),
        low_speed_m_s: float = 1.0,
        max_abs_vy_m_s: float = 25.0,
        adaptive: bool = True,
        alpha: float = 1.0,
        beta: float = 2.0,
        kappa: float = 0.0,
    ) -> None:
        super().__init__(vehicle, mu_nominal, noise, process_noise, measurement_std,
                         initial_std, low_speed_m_s, max_abs_vy_m_s, adaptive)
        self.alpha = alpha
        self.beta = beta
        self.kappa = kappa

    def _graph_key(self) -> tuple:
        return (*super()._graph_key(), float(self.alpha), float(self.beta), float(self.kappa))

    def sigma_points(self, n: int = N_X):
        """filterpy's sigma-point object for ``n`` states (weights ``Wm``, ``Wc``)."""
        from filterpy.kalman import MerweScaledSigmaPoints

        return MerweScaledSigmaPoints(n, self.alpha, self.beta, self.kappa)

    def propagate(self, fd, h, x, p, u_prev, u, dt, q):
        n = x.shape[0]
        points = self.sigma_points(n)
        wm, wc = points.Wm.tolist(), points.Wc.tolist()
        lam = self.alpha**2 * (n + self.kappa) - n
        root = cholesky_lower((n + lam) * p)
        sigmas = [x] + [x + root[:, k] for k in range(n)] + [x - root[:, k] for k in range(n)]
        prop = [fd(s, u_prev, dt) for s in sigmas]
        x_pr = sum((w * s for w, s in zip(wm, prop, strict=True)), ca.SX.zeros(n))
        dx = [s - x_pr for s in prop]
        p_pr = sum((w * d @ d.T for w, d in zip(wc, dx, strict=True)), ca.diag(q) * dt)
        # Redraw the sigma points from the prior (which includes Q) for the measurement, so
        # that on a linear model the UKF is the Kalman filter exactly.
        root_pr = cholesky_lower((n + lam) * p_pr)
        prior = ([x_pr] + [x_pr + root_pr[:, k] for k in range(n)]
                 + [x_pr - root_pr[:, k] for k in range(n)])
        dx = [s - x_pr for s in prior]
        ys = [h(s, u) for s in prior]
        n_y = ys[0].shape[0]
        y_pred = sum((w * y for w, y in zip(wm, ys, strict=True)), ca.SX.zeros(n_y))
        dy = [y - y_pred for y in ys]
        p_yy = sum((w * d @ d.T for w, d in zip(wc, dy, strict=True)), ca.SX.zeros(n_y, n_y))
        p_xy = sum((w * a @ b.T for w, a, b in zip(wc, dx, dy, strict=True)),
                   ca.SX.zeros(n, n_y))
        return x_pr, p_pr, y_pred, p_yy, p_xy
