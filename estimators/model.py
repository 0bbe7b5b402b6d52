"""The estimators' single-track (bicycle) model with IMU-offset states, written once in CasADi.

States (:class:`State`): longitudinal velocity ``vx`` [m/s], lateral velocity ``vy`` [m/s,
+left] and yaw rate ``yaw_rate`` [rad/s], all at the CoG in the body frame, plus the offsets of
the two IMU channels, ``yaw_rate_bias`` [rad/s] and ``ay_bias`` [m/s^2] (a random walk each: a
sensor offset, or gravity on a banked road, which the IMU cannot tell apart). Inputs
(:class:`Input`): road-wheel angle [rad] (steering-wheel angle / steering ratio) and the measured
longitudinal acceleration ``ax`` [m/s^2]. Outputs (:class:`Output`), named like the sensor
channels they predict: ``yaw_rate``, ``ay`` (lateral acceleration at the CoG) and ``vx``.

Equations (one axle force per axle, no roll, no load transfer)::

    alpha_f = delta - atan2(vy + lf r, v)        v = sqrt(vx^2 + v0^2)
    alpha_r =       - atan2(vy - lr r, v)
    F_i     = D_i sin(C atan(B_i alpha_i))        B_i = K_i / (C D_i),  D_i = mu mu_peak Fz_i
    ay      = (F_f cos(delta) + F_r) / m
    dvx/dt  = ax + r vy
    dvy/dt  = ay - r vx
    dr/dt   = (lf F_f cos(delta) - lr F_r) / Iz
    d(bias)/dt = 0
    y       = (r + b_r, ay + b_ay, vx)

Every number comes from :class:`estimators.params.SingleTrackParams` (axle cornering stiffness
``K_i``, peak friction ``mu_peak``, shape ``C``, static axle load ``Fz_i``) and the assumed road
friction ``mu`` (``mu_nominal``, never the true one). Nothing here reads the truth plant's tyre
law. ``v0`` (``low_speed_m_s``) keeps slip angles defined at standstill: no division by zero as
``|vx| -> 0``.

The model is discretised by one classical Runge-Kutta step over the sample interval ``dt``,
which is an input of every discrete function (taken from the time stamps). Jacobians come from
:func:`casadi.jacobian`. Each model is built once per parameter *contents* and cached: editing a
vehicle file gives a new model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from estimators.params import SingleTrackParams, load_single_track

#: Vehicle the estimators use when told nothing else: the sedan identified from the J-turn
#: training grid (the fair default; ``sedan_d_oracle`` is the plant-derived upper bound).
DEFAULT_VEHICLE = "sedan_d"


class State(IntEnum):
    """Index of each state in the state vector."""

    VX = 0
    VY = 1
    YAW_RATE = 2
    YAW_RATE_BIAS = 3
    AY_BIAS = 4


class Input(IntEnum):
    """Index of each input in the input vector."""

    ROAD_WHEEL_ANGLE = 0
    AX = 1


class Output(IntEnum):
    """Index of each output in the output vector (named like the sensor channel)."""

    YAW_RATE = 0
    AY = 1
    VX = 2


#: Index of the road-friction state of the friction-adaptive model (after :class:`State`).
MU = len(State)
STATE_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in State)
#: Sensor channels the outputs predict, in :class:`Output` order.
OUTPUT_CHANNELS: tuple[str, ...] = tuple(o.name.lower() for o in Output)
N_X, N_U, N_Y = len(State), len(Input), len(Output)
#: The lateral states of the linearisation, in order.
LATERAL_STATES: tuple[State, ...] = (State.VY, State.YAW_RATE, State.YAW_RATE_BIAS,
                                     State.AY_BIAS)


@dataclass(frozen=True)
class AxleTyre:
    """One axle's lateral force law ``D sin(C atan(B alpha))``, ``B = K / (C D)``.

    Parameters
    ----------
    cornering_stiffness_n_rad : float
        ``K``, slope at zero slip [N/rad], both tyres.
    peak_force_n : float
        ``D``, peak lateral force [N] at the nominal friction, both tyres.
    shape : float
        ``C`` [1].
    """

    cornering_stiffness_n_rad: float
    peak_force_n: float
    shape: float


@dataclass(frozen=True)
class ModelParams:
    """Numbers of the single-track model (SI units)."""

    mass_kg: float
    yaw_inertia_kgm2: float
    cog_to_front_axle_m: float
    cog_to_rear_axle_m: float
    steering_ratio: float
    front: AxleTyre
    rear: AxleTyre
    low_speed_m_s: float


def model_params(
    vehicle: str | Path | SingleTrackParams = DEFAULT_VEHICLE,
    mu_nominal: float = 1.0,
    low_speed_m_s: float = 1.0,
) -> ModelParams:
    """The model's numbers from the estimators' vehicle parameters.

    Parameters
    ----------
    vehicle : str, Path or SingleTrackParams
        Shipped name, TOML path or parameters (see :func:`estimators.params.load_single_track`).
    mu_nominal : float
        Road friction the model assumes [1], > 0; never the true one.
    low_speed_m_s : float
        ``v0`` of the slip-angle regularisation [m/s], > 0.
    """
    if not mu_nominal > 0:
        raise ValueError(f"mu_nominal: expected > 0 [1], got {mu_nominal!r}")
    if not low_speed_m_s > 0:
        raise ValueError(f"low_speed_m_s: expected > 0 [m/s], got {low_speed_m_s!r}")
    p = load_single_track(vehicle)
    stiffness = (p.cornering_stiffness_front_n_rad, p.cornering_stiffness_rear_n_rad)
    front, rear = (
        AxleTyre(k, mu_nominal * p.peak_friction * fz, p.tyre_shape)
        for k, fz in zip(stiffness, p.static_axle_load_n, strict=True)
    )
    return ModelParams(
        mass_kg=p.mass_kg,
        yaw_inertia_kgm2=p.yaw_inertia_kgm2,
        cog_to_front_axle_m=p.cog_to_front_axle_m,
        cog_to_rear_axle_m=p.cog_to_rear_axle_m,
        steering_ratio=p.steering_ratio,
        front=front,
        rear=rear,
        low_speed_m_s=low_speed_m_s,
    )


def axle_force(alpha: ca.SX, axle: AxleTyre, friction: ca.SX | float = 1.0,
               law: str = "magic") -> ca.SX:
    """Lateral axle force [N] at slip angle ``alpha`` [rad] (positive force for positive alpha).

    Parameters
    ----------
    alpha : SX
        Slip angle [rad].
    axle : AxleTyre
        The axle's law; its peak force is scaled by ``friction``.
    friction : SX or float
        Road friction relative to the axle's (the friction state of the friction-adaptive
        model, [1]); 1 leaves the axle's peak as it is.
    law : {"magic", "saturating"}
        ``"magic"``: ``D sin(C atan(B alpha))``, which falls past its peak (for ``C > 1``):
        there the slope, and a linearisation, changes sign. ``"saturating"``: the same law up
        to its peak (``C atan(B |alpha|) = pi / 2``) and the peak ``D`` beyond, to any slip
        angle (a brush tyre's force at full sliding, without the small fall of the peak to
        the sliding friction): identical to ``"magic"`` below the peak, its slope is never
        negative, so a filter linearised on it never turns its correction around past the
        peak, at 40 deg of slip as at 4. For ``C <= 1`` the two laws are the same.
    """
    c = axle.shape
    d = friction * axle.peak_force_n
    b = axle.cornering_stiffness_n_rad / (c * d)
    if law == "saturating":
        arg = c * ca.atan(b * alpha)
        if c > 1.0:
            arg = ca.fmin(ca.fmax(arg, -math.pi / 2), math.pi / 2)
        return d * ca.sin(arg)
    if law != "magic":
        raise ValueError(f"law: expected 'magic' or 'saturating', got {law!r}")
    return d * ca.sin(c * ca.atan(b * alpha))


class SingleTrackModel:
    """CasADi functions of the single-track model for one parameter set.

    Attributes (all :class:`casadi.Function`, SX, dense)
    ------------------------------------------------------
    f : (x, u) -> dx/dt
    h : (x, u) -> y
    discrete : (x, u, dt) -> x_next
    discrete_jac : (x, u, dt) -> (x_next, dx_next/dx)
    h_jac : (x, u) -> (y, dy/dx)
    utilisation : (x, u) -> tyre utilisation [1] (:meth:`_utilisation`)
    linear : (x, u) -> (A, B, C, D), the continuous Jacobians of f and h
    """

    def __init__(self, params: ModelParams, friction_state: bool = False,
                 law: str = "magic") -> None:
        self.params = params
        self.friction_state = friction_state
        self.law = law
        #: Number of states: :class:`State`, plus :data:`MU` with ``friction_state``.
        self.n_x = N_X + int(friction_state)
        x = ca.SX.sym("x", self.n_x)
        u = ca.SX.sym("u", N_U)
        dt = ca.SX.sym("dt")
        xdot, y = self._equations(x, u)
        self.f = ca.Function("st_f", [x, u], [xdot], ["x", "u"], ["xdot"])
        self.h = ca.Function("st_h", [x, u], [y], ["x", "u"], ["y"])
        x_next = self._rk4(x, u, dt)
        self.discrete = ca.Function("st_fd", [x, u, dt], [x_next], ["x", "u", "dt"], ["x_next"])
        self.discrete_jac = ca.Function(
            "st_fd_jac", [x, u, dt], [x_next, ca.jacobian(x_next, x)],
            ["x", "u", "dt"], ["x_next", "F"],
        )
        self.h_jac = ca.Function("st_h_jac", [x, u], [y, ca.jacobian(y, x)], ["x", "u"],
                                 ["y", "H"])
        self.utilisation = ca.Function("st_util", [x, u], [self._utilisation(x, u)],
                                       ["x", "u"], ["utilisation"])
        self.linear = ca.Function(
            "st_linear", [x, u],
            [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(y, x), ca.jacobian(y, u)],
            ["x", "u"], ["A", "B", "C", "D"],
        )

    def _slips(self, x: ca.SX, u: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX | float]:
        """Front and rear slip angles [rad] and the friction the peaks are scaled by [1]."""
        p = self.params
        vx, vy, r = x[State.VX], x[State.VY], x[State.YAW_RATE]
        delta = u[Input.ROAD_WHEEL_ANGLE]
        lf, lr = p.cog_to_front_axle_m, p.cog_to_rear_axle_m
        # Smooth speed floor instead of an `if`: slip angles stay defined at standstill.
        v = ca.sqrt(vx * vx + p.low_speed_m_s**2)
        alpha_f = delta - ca.atan2(vy + lf * r, v)
        alpha_r = -ca.atan2(vy - lr * r, v)
        # With the friction state the axles' peaks follow the estimated road friction.
        mu = x[MU] if self.friction_state else 1.0
        return alpha_f, alpha_r, mu

    def _utilisation(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Tyre utilisation [1]: the larger axle's linear force demand ``|K alpha|`` over its
        available peak ``mu D`` (1 where a linear tyre would ask for the peak; the Magic
        Formula reaches its peak at ``C tan(pi / (2 C))``, about 3.4 for C = 1.3)."""
        p = self.params
        alpha_f, alpha_r, mu = self._slips(x, u)
        return ca.fmax(
            ca.fabs(p.front.cornering_stiffness_n_rad * alpha_f) / (mu * p.front.peak_force_n),
            ca.fabs(p.rear.cornering_stiffness_n_rad * alpha_r) / (mu * p.rear.peak_force_n))

    def _equations(self, x: ca.SX, u: ca.SX) -> tuple[ca.SX, ca.SX]:
        p = self.params
        vx, vy, r = x[State.VX], x[State.VY], x[State.YAW_RATE]
        delta, ax = u[Input.ROAD_WHEEL_ANGLE], u[Input.AX]
        lf, lr = p.cog_to_front_axle_m, p.cog_to_rear_axle_m
        alpha_f, alpha_r, mu = self._slips(x, u)
        fyf = axle_force(alpha_f, p.front, mu, self.law) * ca.cos(delta)
        fyr = axle_force(alpha_r, p.rear, mu, self.law)
        ay = (fyf + fyr) / p.mass_kg
        xdot = ca.SX.zeros(self.n_x)  # offsets and friction: constants of the model
        xdot[State.VX] = ax + r * vy
        xdot[State.VY] = ay - r * vx
        xdot[State.YAW_RATE] = (lf * fyf - lr * fyr) / p.yaw_inertia_kgm2
        y = ca.SX.zeros(N_Y)
        # The offsets are constants of the model (random walks only through the filters' Q).
        y[Output.YAW_RATE] = r + x[State.YAW_RATE_BIAS]
        y[Output.AY] = ay + x[State.AY_BIAS]
        y[Output.VX] = vx
        return xdot, y

    def _rk4(self, x: ca.SX, u: ca.SX, dt: ca.SX) -> ca.SX:
        # Inputs held over the interval (zero-order hold, as the samples are).
        f = ca.Function("f", [x, u], [self._equations(x, u)[0]])
        k1 = f(x, u)
        k2 = f(x + dt / 2 * k1, u)
        k3 = f(x + dt / 2 * k2, u)
        k4 = f(x + dt * k3, u)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def dynamics(self, t: float, x: np.ndarray, u: np.ndarray, params: object = None) -> np.ndarray:
        """``dx/dt`` in python-control's signature ``f(t, x, u, params)`` (time-invariant)."""
        return np.asarray(self.f(x, u)).ravel()

    def output(self, t: float, x: np.ndarray, u: np.ndarray, params: object = None) -> np.ndarray:
        """``y`` in python-control's signature ``h(t, x, u, params)``."""
        return np.asarray(self.h(x, u)).ravel()

    def lateral_linearisation(self, vx: float, with_bias: bool = False) -> tuple[np.ndarray, ...]:
        """Linear lateral model at straight running, speed ``vx`` [m/s].

        Parameters
        ----------
        vx : float
            Longitudinal speed [m/s] of the operating point.
        with_bias : bool
            Include the two offset states (:data:`LATERAL_STATES`); else only (vy, yaw_rate).

        Returns
        -------
        A, B, C, D : ndarray
            States (vy, yaw_rate[, yaw_rate_bias, ay_bias]), input road-wheel angle, outputs
            (yaw_rate, ay): ``dx/dt = A x + B delta``, ``y = C x + D delta``.
        """
        x0 = np.zeros(self.n_x)
        x0[State.VX] = vx
        if self.friction_state:
            x0[MU] = 1.0
        a, b, c, d = (np.asarray(m) for m in self.linear(x0, np.zeros(N_U)))
        s = list(LATERAL_STATES if with_bias else LATERAL_STATES[:2])
        o = [Output.YAW_RATE, Output.AY]
        i = [Input.ROAD_WHEEL_ANGLE]
        return a[np.ix_(s, s)], b[np.ix_(s, i)], c[np.ix_(o, s)], d[np.ix_(o, i)]


@lru_cache(maxsize=32)
def _cached(vehicle: SingleTrackParams, mu_nominal: float, low_speed_m_s: float,
            friction_state: bool, law: str) -> SingleTrackModel:
    # Keyed by the parameters' contents (a frozen dataclass hashes its fields), not by a name:
    # an edited file is a new model.
    return SingleTrackModel(model_params(vehicle, mu_nominal, low_speed_m_s), friction_state,
                            law)


def single_track(
    vehicle: str | Path | SingleTrackParams = DEFAULT_VEHICLE,
    mu_nominal: float = 1.0,
    low_speed_m_s: float = 1.0,
    friction_state: bool = False,
    law: str = "magic",
) -> SingleTrackModel:
    """The (cached) model for a vehicle name, TOML path or parameters; see :func:`model_params`.

    With ``friction_state`` the road friction is a sixth state (:data:`MU`, relative to
    ``mu_nominal``) that scales both axles' peaks; ``law`` is the axle law
    (:func:`axle_force`). The file is read on every call, so the cache follows its current
    contents.
    """
    return _cached(load_single_track(vehicle), float(mu_nominal), float(low_speed_m_s),
                   bool(friction_state), str(law))
