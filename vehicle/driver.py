"""The driver: a speed controller on the pedals and a pure-pursuit path follower on the wheel.

Both are vectorized over a batch of runs and hold their own small state arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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

    def __call__(self, target_m_s: np.ndarray, speed_m_s: np.ndarray,
                 dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Pedal commands ``(throttle, brake)`` in 0..1 for this step."""
        g = self.g
        err = target_m_s - speed_m_s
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
        return throttle, brake


@dataclass(frozen=True, kw_only=True)
class PathFollowerGains:
    """Pure pursuit with a speed-dependent look-ahead and a first-order steering lag."""

    lookahead_min_m: float = 5.0
    lookahead_time_s: float = 0.9
    steering_lag_s: float = 0.08
    max_steering_rate_rad_s: float = 15.0  # ~ 860 deg/s, a quick human driver


class PathFollower:
    """Pure-pursuit driver on a path given as lateral offset over longitudinal distance.

    The path is ``y_ref(x)`` in world coordinates (a lane-change course along the x axis);
    the look-ahead point is found on it at distance ``L_d = max(lookahead_min, t_la * vx)``
    ahead, and the road-wheel angle is the bicycle-model pure-pursuit law
    ``delta = atan(2 l sin(eta) / L_d)`` with ``eta`` the look-ahead bearing in the body frame
    and ``l`` the wheelbase. The command is then lagged and rate-limited like a human arm.
    """

    def __init__(self, n: int, path_x: np.ndarray, path_y: np.ndarray, wheelbase_m: float,
                 steering_ratio: float, max_wheel_angle_rad: float,
                 gains: PathFollowerGains | None = None) -> None:
        self.g = gains or PathFollowerGains()
        self.path_x = np.asarray(path_x, dtype=float)
        self.path_y = np.asarray(path_y, dtype=float)  # shape (n, len(path_x))
        self.wheelbase = wheelbase_m
        self.ratio = steering_ratio
        self.max_sw = max_wheel_angle_rad
        self.sw = np.zeros(n)

    def __call__(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, vx: np.ndarray,
                 dt: float) -> np.ndarray:
        """Steering-wheel angle (rad) for this step."""
        g = self.g
        ld = np.maximum(g.lookahead_min_m, g.lookahead_time_s * np.abs(vx))
        # Look-ahead point: along the course (x axis) ld ahead, approximately on the path.
        xt = x + ld * np.cos(yaw)
        idx = _clip(np.searchsorted(self.path_x, xt), 1, len(self.path_x) - 1)
        x0, x1 = self.path_x[idx - 1], self.path_x[idx]
        rows = np.arange(len(x))
        y0, y1 = self.path_y[rows, idx - 1], self.path_y[rows, idx]
        yt = y0 + (y1 - y0) * _clip((xt - x0) / (x1 - x0), 0.0, 1.0)
        dx, dy = xt - x, yt - y
        eta = np.arctan2(dy, dx) - yaw
        dist = np.hypot(dx, dy)
        delta = np.arctan2(2.0 * self.wheelbase * np.sin(eta), dist)
        target = _clip(delta * self.ratio, -self.max_sw, self.max_sw)
        rate = _clip((target - self.sw) / g.steering_lag_s, -g.max_steering_rate_rad_s,
                       g.max_steering_rate_rad_s)
        self.sw = self.sw + dt * rate
        return self.sw
