"""The symbolic algebra of the Gaussian filters' measurement update, and the packing of a
CasADi function into one input and one output vector (:mod:`estimators.gaussian`).

The update is written once for every filter: a Kalman update with a 0/1 mask over the
channels, the per-channel chi-square gate and the bounded Sage-Husa adaptation of R (see the
:mod:`estimators.gaussian` docstring for the equations and their sources).
"""

from __future__ import annotations

import casadi as ca


def masked_update(x_prior, p_prior, y_pred, p_yy, p_xy, z, mask, r_var):
    """Symbolic Kalman update with a 0/1 mask over the measurement channels.

    Returns ``x, P, innovation, NIS, S``. ``P`` is symmetrised (the subtraction form is not
    symmetric to rounding).
    """
    m = ca.diag(mask)
    s = m @ p_yy @ m + ca.diag(r_var)
    p_xy_m = p_xy @ m
    nu = mask * (z - y_pred)
    s_inv = ca.inv(s)
    k = p_xy_m @ s_inv
    x = x_prior + k @ nu
    p = p_prior - k @ s @ k.T
    p = 0.5 * (p + p.T)
    nis = nu.T @ s_inv @ nu
    return x, p, nu, nis, s


def gated_adaptive_update(x_prior, p_prior, y_pred, p_yy, p_xy, z, mask, r_var, gate2, lam,
                          r_lo, r_hi):
    """Gate each channel, update, and adapt R (see the module docstring); symbolic.

    Returns ``x, P, innovation, NIS, accepted, r_var_new, log_det_s`` (``log det S`` of the
    accepted channels).
    """
    nu_raw = mask * (z - y_pred)
    s_diag = ca.diag(p_yy) + r_var
    accepted = mask * (nu_raw * nu_raw <= gate2 * s_diag)
    x, p, nu, nis, s = masked_update(x_prior, p_prior, y_pred, p_yy, p_xy, z, accepted, r_var)
    # Residual after the update and the posterior output covariance, to first order:
    # eps = nu - P_yy M S^-1 nu, H P+ H' = P_yy - P_yy M S^-1 M P_yy.
    m = ca.diag(accepted)
    gain_y = p_yy @ m @ ca.inv(s)
    eps = nu - gain_y @ nu
    post = ca.diag(p_yy - gain_y @ m @ p_yy)
    # A rejected channel contributes its innovation clipped at the gate.
    eps2 = ca.if_else(accepted > 0, eps * eps, ca.fmin(nu_raw * nu_raw, gate2 * s_diag))
    matched = (1 - lam) * r_var + lam * (eps2 + post)
    r_new = ca.if_else(mask > 0, ca.fmin(ca.fmax(matched, r_lo), r_hi), r_var)
    # log det of the accepted channels' S (the others contribute their r_i to det S).
    log_det = ca.log(ca.det(s)) - ca.sum1((1 - accepted) * ca.log(r_var))
    return x, p, nu, nis, accepted, r_new, log_det


def leading_minors(p) -> ca.SX:
    """The leading principal minors of ``p``: all > 0 iff ``p`` is positive definite."""
    return ca.vertcat(*[ca.det(p[:k, :k]) for k in range(1, p.shape[0] + 1)])
