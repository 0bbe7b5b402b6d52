"""Gaussian filters on the single-track model: what the EKF and the UKF share.

Both filters are one :class:`GaussianFilter`; they differ only in :meth:`propagate`, how a
Gaussian ``(x, P)`` is pushed through the discrete model and the measurement model (Jacobians for
the EKF, sigma points for the UKF). The rest, written once here, is the measurement update, the
handling of missing measurements, the covariance hygiene and the divergence guard.

The whole step (propagation and update) is one symbolic CasADi graph, compiled to C once per
parameter set (:mod:`estimators.codegen`): a step costs one call. The algebra is filterpy's
(``filterpy.kalman.ExtendedKalmanFilter``, ``UnscentedKalmanFilter`` with
``MerweScaledSigmaPoints``); the tests check the two agree step by step.

Missing measurements: a channel without a finite reading gets mask 0. Its row of the predicted
measurement covariance and of the cross covariance is zeroed and its innovation is 0, so its
gain column is exactly 0: identical to leaving the channel out, with no Python branch. A sample
with no channel at all is a pure prediction.
"""

from __future__ import annotations

import math
from typing import ClassVar

import casadi as ca
import numpy as np

from estimators.base import Estimator, Tags
from estimators.codegen import compiled
from estimators.model import N_X, N_Y, Input, State, single_track
from estimators.validation import InstanceOf, Interval, Nullable, PathLike, Tuple

_STEP_CACHE: dict[tuple, tuple[ca.Function, dict]] = {}
#: Longest interval [s] integrated in one Runge-Kutta step; longer gaps are split.
MAX_STEP_S = 0.02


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


def leading_minors(p) -> ca.SX:
    """The leading principal minors of ``p``: all > 0 iff ``p`` is positive definite."""
    return ca.vertcat(*[ca.det(p[:k, :k]) for k in range(1, p.shape[0] + 1)])


class GaussianFilter(Estimator):
    """Base of the EKF and the UKF; see the module docstring.

    Parameters
    ----------
    vehicle : str
        Vehicle preset name or TOML path (the plant's parameter files).
    mu_nominal : float
        Road friction the model assumes [1]; never the true one.
    process_noise : tuple of 3 float, optional
        Spectral densities of the process noise on (vx, vy, yaw_rate)
        [(m/s)^2/s, (m/s)^2/s, (rad/s)^2/s]; ``Q = diag(q) dt``. Default
        :data:`estimators.noise.PROCESS_NOISE_DEFAULT`.
    measurement_std : tuple of 3 float, optional
        Standard deviations of (yaw_rate [rad/s], ay [m/s^2], vx [m/s]). Default derived from
        ``sensor_spec`` by :func:`estimators.noise.measurement_std`.
    sensor_spec : str
        Sensor spec name for the default measurement noise.
    initial_std : tuple of 3 float
        Initial standard deviations of (vx [m/s], vy [m/s], yaw_rate [rad/s]).
    low_speed_m_s : float
        Speed floor of the model's slip angles [m/s].
    max_abs_vy_m_s : float
        Divergence guard: a ``|vy|`` above this [m/s] re-initialises the filter.

    Attributes
    ----------
    innovation_ : ndarray, shape (3,)
        Last innovation (yaw_rate, ay, vx), 0 where there was no measurement.
    nis_ : float
        Last normalised innovation squared.
    nis_dof_ : int
        Number of channels measured at the last step (NIS degrees of freedom).
    events_ : list of (float, str)
        ``(t, reason)`` of every re-initialisation by the divergence guard.
    """

    required_channels = ("steering_wheel_angle", "ax", "yaw_rate", "ay", "vx")
    outputs = ("vy", "vx", "yaw_rate", "vy_var")
    tags = Tags(gives_covariance=True, gives_nis=True)
    _kind: ClassVar[str] = ""
    _parameter_constraints = {
        "vehicle": PathLike(),
        "mu_nominal": Interval(0, 1.5, closed="right"),
        # Spectral densities may be 0 (a channel without process noise), never negative.
        "process_noise": Nullable(Tuple(3, Interval(0, None, closed="left"))),
        # 0 would make the innovation covariance singular when a channel is missing.
        "measurement_std": Nullable(Tuple(3, Interval(0, None, closed="neither"))),
        "sensor_spec": InstanceOf(str),
        "initial_std": Tuple(3, Interval(0, None, closed="neither")),
        "low_speed_m_s": Interval(0, None, closed="neither"),
        "max_abs_vy_m_s": Interval(0, None, closed="neither"),
    }

    def __init__(
        self,
        vehicle: str = "sedan_d",
        mu_nominal: float = 1.0,
        process_noise: tuple[float, float, float] | None = None,
        measurement_std: tuple[float, float, float] | None = None,
        sensor_spec: str = "default",
        initial_std: tuple[float, float, float] = (1.0, 1.0, 0.1),
        low_speed_m_s: float = 1.0,
        max_abs_vy_m_s: float = 25.0,
    ) -> None:
        self.vehicle = vehicle
        self.mu_nominal = mu_nominal
        self.process_noise = process_noise
        self.measurement_std = measurement_std
        self.sensor_spec = sensor_spec
        self.initial_std = initial_std
        self.low_speed_m_s = low_speed_m_s
        self.max_abs_vy_m_s = max_abs_vy_m_s

    # --- what subclasses define ------------------------------------------------------------
    def propagate(self, fd: ca.Function, h: ca.Function, x, p, u_prev, u, dt, q):
        """Push ``N(x, P)`` through the model (symbolically).

        Returns ``(x_prior, P_prior, y_pred, P_yy, P_xy)``, ``P_yy`` without the measurement
        noise.
        """
        raise NotImplementedError

    # --- the shared step ---------------------------------------------------------------
    def step_function(self, fd: ca.Function, h: ca.Function) -> ca.Function:
        """The symbolic filter step for discrete model ``fd(x, u, dt)`` and output ``h(x, u)``.

        Inputs ``x, P, u_prev, u, dt, z, mask, q, r_var``; outputs ``x, P, innovation, nis,
        minors``.
        """
        n_u = fd.size1_in(1)
        x = ca.SX.sym("x", N_X)
        p = ca.SX.sym("P", N_X, N_X)
        u_prev = ca.SX.sym("u_prev", n_u)
        u = ca.SX.sym("u", n_u)
        dt = ca.SX.sym("dt")
        z = ca.SX.sym("z", N_Y)
        mask = ca.SX.sym("mask", N_Y)
        q = ca.SX.sym("q", N_X)
        r_var = ca.SX.sym("r_var", N_Y)
        x_pr, p_pr, y_pred, p_yy, p_xy = self.propagate(fd, h, x, p, u_prev, u, dt, q)
        x_new, p_new, nu, nis, _ = masked_update(x_pr, p_pr, y_pred, p_yy, p_xy, z, mask, r_var)
        return ca.Function(
            f"{self._kind}_step",
            [x, p, u_prev, u, dt, z, mask, q, r_var],
            [x_new, p_new, nu, nis, leading_minors(p_new)],
            ["x", "P", "u_prev", "u", "dt", "z", "mask", "q", "r_var"],
            ["x_new", "P_new", "innovation", "nis", "minors"],
        )

    def _graph_key(self) -> tuple:
        """The parameters the symbolic step depends on (the cache key of its graph)."""
        return (str(self.vehicle), float(self.mu_nominal), float(self.low_speed_m_s))

    def _reset(self) -> None:
        from estimators.noise import PROCESS_NOISE_DEFAULT, measurement_std

        model = single_track(self.vehicle, self.mu_nominal, self.low_speed_m_s)
        key = (type(self), self._graph_key())
        if key not in _STEP_CACHE:
            _STEP_CACHE[key] = packed(self.step_function(model.discrete, model.h))
        self.fn_ = compiled(_STEP_CACHE[key][0])
        self.layout_ = _STEP_CACHE[key][1]
        lay = self.layout_
        w = self.fn_.inputs[0][:, 0]
        w[lay["q"]] = PROCESS_NOISE_DEFAULT if self.process_noise is None else self.process_noise
        std = measurement_std(self.sensor_spec) if self.measurement_std is None else (
            self.measurement_std)
        w[lay["r_var"]] = np.asarray(std, float) ** 2
        self.p0_ = np.diag(np.asarray(self.initial_std, float) ** 2).ravel(order="F")
        w[lay["P"]] = self.p0_
        w[lay["u"]] = 0.0
        self.ratio_ = model.params.steering_ratio
        self.started_ = False
        self.nis_ = 0.0
        self.nis_dof_ = 0
        self.events_: list[tuple[float, str]] = []

    @property
    def innovation_(self) -> np.ndarray:
        return self.fn_.outputs[0][self.layout_["out_innovation"], 0].copy()

    @property
    def x_(self) -> np.ndarray:
        """Current state estimate (see :class:`estimators.model.State`)."""
        return self.fn_.inputs[0][self.layout_["x"], 0].copy()

    @property
    def P_(self) -> np.ndarray:
        """Current covariance, shape (3, 3)."""
        return self.fn_.inputs[0][self.layout_["P"], 0].reshape(N_X, N_X, order="F").copy()

    def _step(self, t: float, dt: float, z: tuple[float, ...]) -> tuple[float, ...]:
        swa, ax, yaw_rate, ay, vx = z
        lay = self.layout_
        w = self.fn_.inputs[0][:, 0]
        w[lay["u_prev"]] = w[lay["u"]]
        # A missing input is held at its last value.
        if swa == swa:
            w[lay["u"].start + Input.ROAD_WHEEL_ANGLE] = swa / self.ratio_
        if ax == ax:
            w[lay["u"].start + Input.AX] = ax
        meas = (yaw_rate, ay, vx)
        if not self.started_:  # first sample: start from what is measured
            self._initialise(meas)
            self.started_ = True
            return self._outputs(w)
        z0, m0 = lay["z"].start, lay["mask"].start
        n_sub = max(1, math.ceil(dt / MAX_STEP_S - 1e-9))
        w[lay["dt"]] = dt / n_sub
        w[lay["mask"]] = 0.0
        out = self.fn_.outputs[0][:, 0]
        state, out_state = lay["state"], lay["out_state"]
        for _ in range(n_sub - 1):  # a gap in the time stamps: predict only
            self.fn_.call()
            w[state] = out[out_state]
        dof = 0
        for i, v in enumerate(meas):
            if v == v:  # not NaN (non-finite readings arrive as NaN)
                w[z0 + i] = v
                w[m0 + i] = 1.0
                dof += 1
        self.fn_.call()
        o = out.tolist()
        self.nis_ = o[lay["out_nis"]]
        self.nis_dof_ = dof
        mn = lay["out_minors"]
        vy = o[lay["out_state"].start + State.VY]
        if o[mn.start] > 0 and o[mn.start + 1] > 0 and o[mn.start + 2] > 0 and (
            abs(vy) < self.max_abs_vy_m_s and all(map(math.isfinite, o))
        ):
            w[state] = out[out_state]
        else:
            self.events_.append((t, f"re-initialised: vy={vy!r}, minors={o[mn]!r}"))
            self._initialise(meas)
        return self._outputs(w)

    def _initialise(self, meas: tuple[float, float, float]) -> None:
        lay = self.layout_
        w = self.fn_.inputs[0][:, 0]
        x = np.zeros(N_X)
        yaw_rate, _, vx = meas
        x[State.VX] = vx if vx == vx else 0.0
        x[State.YAW_RATE] = yaw_rate if yaw_rate == yaw_rate else 0.0
        w[lay["x"]] = x
        w[lay["P"]] = self.p0_

    def _outputs(self, w: np.ndarray) -> tuple[float, ...]:
        lay = self.layout_
        x0, p0 = lay["x"].start, lay["P"].start
        return (float(w[x0 + State.VY]), float(w[x0 + State.VX]),
                float(w[x0 + State.YAW_RATE]), float(w[p0 + State.VY * (N_X + 1)]))


def packed(fn: ca.Function) -> tuple[ca.Function, dict[str, slice | int]]:
    """``fn`` with all inputs stacked into one vector and all outputs into another.

    One flat buffer each way makes a call from Python nearly free. Returns the packed function
    and its layout: input name -> slice, ``"out_" + output name`` -> slice (``out_nis`` an
    index), plus ``state`` / ``out_state``, the slices of ``x`` and ``P`` together.
    """
    layout: dict[str, slice | int] = {}
    pieces, offset = [], 0
    w = ca.SX.sym("w", sum(fn.numel_in(i) for i in range(fn.n_in())))
    for i in range(fn.n_in()):
        n = fn.numel_in(i)
        layout[fn.name_in(i)] = slice(offset, offset + n)
        pieces.append(ca.reshape(w[offset:offset + n], *fn.size_in(i)))
        offset += n
    outs = fn.call(pieces)
    offset = 0
    for i in range(fn.n_out()):
        n = fn.numel_out(i)
        layout["out_" + fn.name_out(i)] = slice(offset, offset + n)
        offset += n
    layout["out_nis"] = layout["out_nis"].start
    layout["state"] = slice(layout["x"].start, layout["P"].stop)
    layout["out_state"] = slice(layout["out_x_new"].start, layout["out_P_new"].stop)
    return ca.Function(fn.name(), [w], [ca.vertcat(*[ca.vec(o) for o in outs])]), layout
