"""The driver: a speed controller on the pedals and a path follower on the wheel.

:class:`PreviewPathFollower` (a linear-quadratic regulator with preview of the path's
curvature, on the single-track model) drives the ISO 3888-1 double lane change; it replaced a
pure-pursuit follower that cut the course (6 cones hit per DLC at 70 km/h on dry road, peak
|ay| 3.1 m/s^2). Both controllers are vectorized over a batch of runs and hold their own small
state arrays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vehicle.batch_params import distinct, per_run, per_run_vehicles
from vehicle.config import check_range, param
from vehicle.params import VehicleParams
from vehicle.tyre import cornering_stiffness


def _clip(x, lo, hi):
    # np.clip's Python wrapper costs 3x two ufunc calls on the small arrays of a batch step.
    return np.minimum(np.maximum(x, lo), hi)


@dataclass(frozen=True, kw_only=True)
class SpeedControllerGains:
    """PI speed control with a feed-forward of the road load.

    ``kp_per_m_s`` and ``ki_per_m`` map speed error to a pedal command in -1..1; positive goes to
    the throttle, negative to the brake (scaled by ``brake_gain``).
    """

    kp_per_m_s: float = 0.25
    ki_per_m: float = 0.08
    brake_gain: float = 0.5
    integrator_limit: float = 1.0
    #: Firm standstill hold (runs that ask for it, see :meth:`SpeedController.__call__`): the
    #: brake pedal (0..1) a driver stands on while the target says "stand", and the speed
    #: (m/s) below which the car counts as stopping. 0.4 of the presets' 5.5-16 kN m of
    #: brake torque holds the sedan still against its idle creep in reverse on an 8 deg grade
    #: either way (tests/vehicle/test_reverse.py checks 4 deg).
    hold_brake: float = 0.4
    hold_speed_m_s: float = 0.3


class SpeedController:
    """Holds a target speed with throttle and brake (PI with anti-windup).

    Parameters
    ----------
    n : int
        Batch size.
    gains : SpeedControllerGains
        Controller gains.
    initial_throttle : array (n,), optional
        Integrator preset so a run starting at speed needs no large transient.
    """

    def __init__(self, n: int, gains: SpeedControllerGains | None = None,
                 initial_throttle: np.ndarray | None = None) -> None:
        self.g = gains or SpeedControllerGains()
        self.integral = (np.zeros(n) if initial_throttle is None
                         else np.asarray(initial_throttle, dtype=float).copy())

    def __call__(self, target_m_s: np.ndarray, speed_m_s: np.ndarray, dt: float,
                 direction: np.ndarray | None = None, firm_hold: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Pedal commands ``(throttle, brake)`` in 0..1 for this step.

        Parameters
        ----------
        target_m_s, speed_m_s : array (n,)
            Target and actual longitudinal speed, m/s (negative backwards).
        dt : float
            Step, s.
        direction : array (n,), optional
            +1 where the engaged gear drives the car forwards, -1 in reverse (default: +1
            everywhere). The throttle pushes the car the gear's way, so the error is taken
            along it: in reverse, a target of -1.5 m/s at -1 m/s asks for throttle, and the
            standstill target (:data:`vehicle.profiles.STANDSTILL_TARGET_M_S`, slightly "against
            the gear") times the direction asks for the brake either way.
        firm_hold : bool array (n,), optional
            Runs whose driver, asked to stand (a target at or "behind" zero along the
            direction) and slower than ``hold_speed_m_s``, closes the throttle and stands on
            the brake (``hold_brake``) instead of following the PI law, whose integral is
            reset: the car then stays put on a grade either way and against the idle creep,
            and moves off from a clean integrator. (Off by default: the records of the
            forward manoeuvres were made without it.)
        """
        g = self.g
        err = target_m_s - speed_m_s
        if direction is not None:
            err = direction * err
        u_p = g.kp_per_m_s * err
        u = u_p + self.integral
        saturated = ((u >= 1.0) & (err > 0)) | ((u <= -1.0) & (err < 0))
        self.integral = np.where(
            saturated, self.integral,
            _clip(self.integral + dt * g.ki_per_m * err, -g.integrator_limit,
                    g.integrator_limit),
        )
        u = _clip(u_p + self.integral, -1.0, 1.0)
        throttle = _clip(u, 0.0, 1.0)
        brake = _clip(-u * g.brake_gain, 0.0, 1.0)
        if firm_hold is not None and firm_hold.any():
            ahead = target_m_s if direction is None else direction * target_m_s
            standing = firm_hold & (ahead <= 0.0) & (np.abs(speed_m_s) < g.hold_speed_m_s)
            throttle = np.where(standing, 0.0, throttle)
            brake = np.where(standing, np.maximum(brake, g.hold_brake), brake)
            self.integral = np.where(standing, 0.0, self.integral)
        return throttle, brake


@dataclass(frozen=True, kw_only=True)
class PreviewGains:
    """Weights and timing of :class:`PreviewPathFollower` (SI units).

    The follower is a discrete linear-quadratic regulator with preview (Tomizuka's optimal
    preview control) on the linear single-track model: it minimises
    ``sum (e/e_scale)^2 + (dpsi/heading_scale)^2 + (delta_cmd/steer_scale)^2`` over an infinite
    horizon, knowing the path's curvature ``preview_s`` ahead.

    Parameters
    ----------
    lateral_error_scale_m : float
        Lateral error that costs as much as ``steer_scale_rad`` of steering (m).
    heading_error_scale_rad : float
        Heading error scale (rad).
    steer_scale_rad : float
        Road-wheel command scale (rad).
    preview_s : float
        Preview horizon (s).
    control_period_s : float
        The driver's update period (s): the command is held between updates.
    max_front_slip_rad : float
        The command is kept within this slip angle of the front axle's direction of travel
        (rad): past the tyres' peak more lock only scrubs, and a test driver does not wind on
        full lock when the front washes out on a slippery road.
    steering_lag_s, max_steering_rate_rad_s : float
        First-order lag (s) and rate limit (rad/s) of the driver's arm, at the steering wheel.
    """

    lateral_error_scale_m: float = param("m", gt=0, le=10, default=0.02)
    heading_error_scale_rad: float = param("rad", gt=0, le=1.0, default=0.05)
    steer_scale_rad: float = param("rad", gt=0, le=1.0, default=0.01)
    preview_s: float = param("s", gt=0, le=10, default=1.5)
    control_period_s: float = param("s", gt=0, le=1.0, default=0.01)
    max_front_slip_rad: float = param("rad", gt=0, le=0.5, default=0.12)
    steering_lag_s: float = param("s", gt=0, le=2.0, default=0.05)
    max_steering_rate_rad_s: float = param("rad/s", gt=0, le=50, default=15.0)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            check_range(f.name, float(getattr(self, f.name)), f.metadata)


def axle_cornering_stiffness_n_rad(vehicle: VehicleParams) -> tuple[float, float]:
    """(front, rear) axle cornering stiffness (N/rad) at the static loads."""
    front, rear = vehicle.static_axle_load_n
    tyre_f = getattr(vehicle, "tyre_front", None) or vehicle.tyre
    tyre_r = getattr(vehicle, "tyre_rear", None) or vehicle.tyre
    return (2.0 * float(cornering_stiffness(front / 2, tyre_f)),
            2.0 * float(cornering_stiffness(rear / 2, tyre_r)))


def understeer_gradient_rad_s2_m(vehicle: VehicleParams) -> float:
    """Linear understeer gradient ``K = m/L (l_r/C_f - l_f/C_r)`` (rad of road-wheel angle per
    m/s^2 of lateral acceleration) from the axles' cornering stiffness at static load."""
    c_f, c_r = axle_cornering_stiffness_n_rad(vehicle)
    lf, lr = vehicle.cog_to_front_axle_m, vehicle.cog_to_rear_axle_m
    return vehicle.mass_kg / vehicle.wheelbase_m * (lr / c_f - lf / c_r)


#: States of the follower's design model, in order.
PREVIEW_STATES = ("vy", "yaw_rate", "lateral_error", "heading_error", "road_wheel_angle")


def preview_gains(vehicle: VehicleParams, speed_m_s: float, gains: PreviewGains
                  ) -> tuple[np.ndarray, np.ndarray]:
    """State gain ``K`` (5,) and preview gains ``K_w`` (N,) of the LQ preview law
    ``u = -K x - sum_j K_w[j] kappa(s + v j T)`` at one speed (m/s, > 0).

    Model (continuous, then zero-order hold at ``T = control_period_s``): the linear
    single-track model in ``vy`` (m/s) and ``yaw_rate`` (rad/s) with the axle stiffnesses of
    :func:`axle_cornering_stiffness_n_rad`, the path errors ``e' = vy + v dpsi`` and
    ``dpsi' = r - v kappa``, and the arm's first-order lag ``delta' = (u - delta) / tau``.
    """
    from scipy.linalg import expm, solve_discrete_are

    v = float(speed_m_s)
    if not v > 0:
        raise ValueError(f"speed_m_s: expected > 0 [m/s], got {speed_m_s}")
    c_f, c_r = axle_cornering_stiffness_n_rad(vehicle)
    m, iz = vehicle.mass_kg, vehicle.yaw_inertia_kgm2
    a, b = vehicle.cog_to_front_axle_m, vehicle.cog_to_rear_axle_m
    tau = gains.steering_lag_s
    ac = np.zeros((6, 6))  # 5 states + the curvature, held over a period
    ac[0, :2] = (-(c_f + c_r) / (m * v), (c_r * b - c_f * a) / (m * v) - v)
    ac[0, 4] = c_f / m
    ac[1, :2] = ((c_r * b - c_f * a) / (iz * v), -(c_f * a * a + c_r * b * b) / (iz * v))
    ac[1, 4] = c_f * a / iz
    ac[2, 0], ac[2, 3] = 1.0, v
    ac[3, 1], ac[3, 5] = 1.0, -v
    ac[4, 4] = -1.0 / tau
    bc = np.zeros((6, 1))
    bc[4, 0] = 1.0 / tau
    t = gains.control_period_s
    # Zero-order hold of [A B; 0 0] gives the discrete A, B and the curvature's column E.
    big = np.zeros((7, 7))
    big[:6, :6], big[:6, 6:] = ac * t, bc * t
    phi = expm(big)
    ad, bd, ed = phi[:5, :5], phi[:5, 6:7], phi[:5, 5:6]
    q = np.diag([0.0, 0.0, gains.lateral_error_scale_m**-2, gains.heading_error_scale_rad**-2,
                 0.0])
    r = np.array([[gains.steer_scale_rad**-2]])
    p = solve_discrete_are(ad, bd, q, r)
    s_inv = 1.0 / float(r[0, 0] + (bd.T @ p @ bd)[0, 0])
    k = s_inv * (bd.T @ p @ ad).ravel()
    a_cl_t = (ad - bd @ k[None, :]).T
    n_prev = max(1, int(round(gains.preview_s / t)))
    kw = np.empty(n_prev)
    vec = p @ ed
    for j in range(n_prev):
        kw[j] = s_inv * float((bd.T @ vec)[0, 0])
        vec = a_cl_t @ vec
    return k, kw


class _SteeringDriver:
    """What both preview drivers hold: the gains, the car's steering geometry and the arm's
    state (held angle, target, time of the next control update).

    ``vehicle`` is one parameter set for the batch or one per run (cars and their perturbed
    variants, :mod:`vehicle.batch_params`): the driver knows the car it drives, so each run's
    gains are designed for its own vehicle; :attr:`vehicles` lists the distinct sets and
    :attr:`vehicle_index` gives each run's.
    """

    def __init__(self, n: int, vehicle: VehicleParams | Sequence[VehicleParams],
                 gains: PreviewGains | None) -> None:
        per_run_sets = per_run_vehicles(vehicle, n)
        self.vehicles, self.vehicle_index = distinct(per_run_sets)
        self.g = gains or PreviewGains()
        self.ratio = per_run([v.steering_ratio for v in per_run_sets])
        self.lf = per_run([v.cog_to_front_axle_m for v in per_run_sets])
        self.max_sw = per_run([v.max_steering_wheel_angle_rad for v in per_run_sets])
        self.sw = np.zeros(n)
        self.target = np.zeros(n)
        self._next_update = -np.inf


class PreviewPathFollower(_SteeringDriver):
    """Path follower: linear-quadratic regulator with preview of the path's curvature.

    The path is the CoG's lateral offset ``y_ref(x)`` along the course (x axis), one row per
    run. Every ``control_period_s`` the driver measures (from the true state: the driver sees
    where the car goes) the lateral error ``e`` and heading error ``dpsi`` against the path, the
    lateral velocity and yaw rate, and the road-wheel angle it holds, and commands
    ``u = -K x - sum_j K_w[j] kappa(s + v j T)`` (:func:`preview_gains`, designed per run at
    its target speed). The command is turned into a steering-wheel angle, clipped to the
    wheel's range, then lagged and rate-limited like a human arm.

    Parameters
    ----------
    n : int
        Batch size.
    path_x : ndarray, shape (m,)
        Uniform, increasing course positions (m).
    path_y : ndarray, shape (n, m)
        The CoG's reference lateral offset per run (m, + left).
    vehicle : VehicleParams or sequence of VehicleParams
        Single-track parameters, steering ratio and range; or one set per run.
    speed_m_s : ndarray, shape (n,)
        Design speed per run (m/s, > 0).
    gains : PreviewGains, optional
    """

    def __init__(self, n: int, path_x: np.ndarray, path_y: np.ndarray,
                 vehicle: VehicleParams | Sequence[VehicleParams], speed_m_s: np.ndarray,
                 gains: PreviewGains | None = None) -> None:
        super().__init__(n, vehicle, gains)
        x = np.asarray(path_x, dtype=float)
        y = np.asarray(path_y, dtype=float)
        if x.ndim != 1 or x.size < 3 or y.shape != (n, x.size):
            raise ValueError(f"path_y: expected shape ({n}, {x.size}) to match path_x, got "
                             f"{y.shape}")
        h = np.diff(x)
        if np.any(h <= 0) or np.ptp(h) > 1e-9 * h[0]:
            raise ValueError("path_x: expected a uniform, increasing grid")
        self.x0, self.h, self.m = float(x[0]), float(h[0]), x.size
        dy = np.gradient(y, self.h, axis=1)
        d2y = np.gradient(dy, self.h, axis=1)
        self.y = y
        self.heading = np.arctan(dy)
        self.curvature = d2y / (1.0 + dy**2) ** 1.5
        self.rows = np.arange(n)
        speeds = np.asarray(speed_m_s, dtype=float)
        cases = list(zip(self.vehicle_index.tolist(), speeds.tolist(), strict=True))
        designs = {c: preview_gains(self.vehicles[c[0]], c[1], self.g) for c in set(cases)}
        self.k = np.stack([designs[c][0] for c in cases])
        self.kw = np.stack([designs[c][1] for c in cases])
        self.preview_t = np.arange(self.kw.shape[1]) * self.g.control_period_s

    def _at(self, table: np.ndarray, xq: np.ndarray) -> np.ndarray:
        """Linear interpolation of a per-run table at course positions ``xq`` (clamped);
        ``xq`` of shape (n,) or (n, k)."""
        u = _clip((xq - self.x0) / self.h, 0.0, self.m - 1.000001)
        i = u.astype(np.intp)
        f = u - i
        rows = self.rows if xq.ndim == 1 else self.rows[:, None]
        return table[rows, i] * (1.0 - f) + table[rows, i + 1] * f

    def __call__(self, t: float, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                 vx: np.ndarray, vy: np.ndarray, yaw_rate: np.ndarray, dt: float) -> np.ndarray:
        """Steering-wheel angle (rad) for this step at time ``t`` (s) from the CoG's position
        (m), heading (rad), body-frame velocity (m/s) and yaw rate (rad/s)."""
        g = self.g
        if t >= self._next_update - 1e-9:
            self._next_update = t + g.control_period_s
            psi_ref = self._at(self.heading, x)
            state = np.stack([vy, yaw_rate, (y - self._at(self.y, x)) * np.cos(psi_ref),
                              yaw - psi_ref, self.sw / self.ratio], axis=1)
            ahead = x[:, None] + np.abs(vx)[:, None] * self.preview_t[None, :]
            u = -np.einsum("ij,ij->i", self.k, state) - np.einsum(
                "ij,ij->i", self.kw, self._at(self.curvature, ahead))
            self.target = _command(u, vx, vy, yaw_rate, self.lf, self.ratio, self.max_sw, g)
        self.sw = _arm(self.sw, self.target, dt, g)
        return self.sw


def _command(u: np.ndarray, vx: np.ndarray, vy: np.ndarray, yaw_rate: np.ndarray, lf: float,
             ratio: float, max_sw: float, g: PreviewGains) -> np.ndarray:
    """Steering-wheel target (rad) for a road-wheel command ``u`` (rad): kept within
    ``max_front_slip_rad`` of the front axle's direction of travel and the wheel's range."""
    v = np.maximum(np.abs(vx), 1.0)
    travel = (vy + lf * yaw_rate) / v  # direction of the front axle's velocity
    u = _clip(u, travel - g.max_front_slip_rad, travel + g.max_front_slip_rad)
    return _clip(u * ratio, -max_sw, max_sw)


def _arm(sw: np.ndarray, target: np.ndarray, dt: float, g: PreviewGains) -> np.ndarray:
    """The driver's arm: first-order lag with a rate limit, one step of ``dt`` (s)."""
    rate = _clip((target - sw) / g.steering_lag_s, -g.max_steering_rate_rad_s,
                 g.max_steering_rate_rad_s)
    return sw + dt * rate


class CircleFollower(_SteeringDriver):
    """Holds the car on a circle with the LQ law of :class:`PreviewPathFollower`, for speeds
    that change slowly (ISO 4138 steady-state circular driving, constant radius).

    The circle of radius ``R`` is centred at ``(0, sign R)`` (``sign`` +1 turns left), tangent
    to the x axis at the origin, driven counter-clockwise for a left turn. The gains are
    designed on a 1 m/s grid of speeds and the one nearest the current speed is used; the
    curvature ahead is the circle's, constant.

    Parameters
    ----------
    n : int
        Batch size.
    radius_m, sign : ndarray, shape (n,)
        Radius (m, > 0) and turn direction (+1 left, -1 right) per run.
    vehicle : VehicleParams or sequence of VehicleParams (one per run)
    max_speed_m_s : float
        Highest speed the gains are designed for (m/s).
    gains : PreviewGains, optional
    """

    def __init__(self, n: int, radius_m: np.ndarray, sign: np.ndarray,
                 vehicle: VehicleParams | Sequence[VehicleParams], max_speed_m_s: float,
                 gains: PreviewGains | None = None) -> None:
        super().__init__(n, vehicle, gains)
        self.radius = np.asarray(radius_m, dtype=float)
        self.sign = np.asarray(sign, dtype=float)
        if self.radius.shape != (n,) or np.any(self.radius <= 0):
            raise ValueError(f"radius_m: expected {n} values > 0 [m], got {radius_m!r}")
        self.speeds = np.arange(1.0, max(max_speed_m_s, 1.0) + 2.0, 1.0)
        # Gains by (vehicle, speed on the grid); a run looks up its own vehicle's row.
        designs = [[preview_gains(veh, v, self.g) for v in self.speeds] for veh in self.vehicles]
        self.k = np.stack([np.stack([d[0] for d in row]) for row in designs])
        self.kw_sum = np.array([[d[1].sum() for d in row] for row in designs])

    def errors(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """(lateral error in m, + left of the circle; heading error in rad, wrapped)."""
        dx, dy = x, y - self.sign * self.radius
        e = self.sign * (self.radius - np.hypot(dx, dy))
        psi_ref = np.arctan2(dy, dx) + self.sign * (np.pi / 2)
        return e, np.angle(np.exp(1j * (yaw - psi_ref)))

    def __call__(self, t: float, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                 vx: np.ndarray, vy: np.ndarray, yaw_rate: np.ndarray, dt: float) -> np.ndarray:
        """Steering-wheel angle (rad) for this step (arguments as
        :meth:`PreviewPathFollower.__call__`)."""
        g = self.g
        if t >= self._next_update - 1e-9:
            self._next_update = t + g.control_period_s
            e, dpsi = self.errors(x, y, yaw)
            j = np.clip(np.rint(np.abs(vx)) - self.speeds[0], 0, self.speeds.size - 1)
            j = j.astype(np.intp)
            state = np.stack([vy, yaw_rate, e, dpsi, self.sw / self.ratio], axis=1)
            vi = self.vehicle_index
            u = -np.einsum("ij,ij->i", self.k[vi, j], state) - self.kw_sum[vi, j] * (
                self.sign / self.radius)
            self.target = _command(u, vx, vy, yaw_rate, self.lf, self.ratio, self.max_sw, g)
        self.sw = _arm(self.sw, self.target, dt, g)
        return self.sw
