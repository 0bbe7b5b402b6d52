"""The ESP's longitudinal-speed estimate from the measured wheel speeds (the ``vx`` channel)."""

from __future__ import annotations

import numpy as np

from vehicle.params import VehicleParams

#: ESP vx estimator: measured ax (m/s^2) below which the car counts as braking. Coasting drag
#: of this car is about -0.3 to -0.5 m/s^2 at motorway speed, so -0.5 separates real braking
#: (where every wheel may carry brake slip and the fastest one is the best speed reference).
ESP_BRAKING_AX_M_S2 = -0.5
#: ...and only while the measured throttle is below this (1): with throttle applied the driven
#: wheels may carry drive slip, so the fastest wheel is not trusted then.
ESP_BRAKING_MAX_THROTTLE = 0.05
#: Slack (m/s^2) added to |measured ax| in the estimate's slope limit. It covers the terms the
#: specific force misses in dvx/dt (yaw_rate * vy, up to about 1 m/s^2 in a J-turn) and the
#: accelerometer's noise and offset.
ESP_SLOPE_MARGIN_M_S2 = 2.0
#: Absolute cap (m/s^2) on the estimate's slope: no car on tyres accelerates or brakes harder.
ESP_MAX_SLOPE_M_S2 = 15.0


def esp_vx_estimate(
    wheel_speeds: np.ndarray,
    yaw_rate: np.ndarray,
    steering_wheel_angle: np.ndarray,
    ax: np.ndarray,
    throttle: np.ndarray,
    period_s: float,
    vehicle: VehicleParams,
) -> np.ndarray:
    """The ESP's longitudinal-speed estimate from measured wheel speeds, per message.

    Algorithm, at every wheel-speed message ``k`` (all inputs are what the ESP has then):

    1. Ground speed of each wheel, ``v_w = omega_w * R`` with ``R = vehicle.wheel_radius_m``
       (free rolling assumed).
    2. Correct each corner to the CoG's longitudinal speed, with the measured yaw rate ``r``.
       A rear wheel at lateral position ``y`` (``+t_r/2`` left, ``-t_r/2`` right) rolls at
       ``vx - r y``, so ``vx_rl = v_rl + r t_r/2`` and ``vx_rr = v_rr - r t_r/2``. A front wheel
       rolls along its heading, steered by ``delta = steering_wheel_angle / steering_ratio``
       (parallel steer). Neglecting the front slip angle, the front axle centre moves along
       that heading (lateral speed ``vx tan(delta)``), so a front wheel rolls at
       ``(vx - r y) cos(delta) + vx tan(delta) sin(delta)``; inverted:
       ``vx_fl = v_fl cos(delta) + r (t_f/2) cos(delta)^2`` and
       ``vx_fr = v_fr cos(delta) - r (t_f/2) cos(delta)^2`` (the cos correction). The residual
       of the front correction is about ``vx * delta * alpha_f`` (front slip angle
       ``alpha_f``, rad): second order, under 0.5 % at delta = 0.1 rad, alpha_f = 0.05 rad.
    3. Combine. Braking (measured ``ax < ESP_BRAKING_AX_M_S2`` with the throttle below
       ``ESP_BRAKING_MAX_THROTTLE``): every wheel may carry brake slip, so take the fastest
       corrected wheel. Otherwise (driving, coasting): the mean of the non-driven axle's two
       corrected wheels, which carry no drive slip (``vehicle.powertrain.driven_axle``).
    4. Limit the slope: ``|v_k - v_(k-1)| <= min(|ax_k| + ESP_SLOPE_MARGIN_M_S2,
       ESP_MAX_SLOPE_M_S2) * period_s``, so a spinning or locking wheel (or all four in an ABS
       cycle) cannot drag the estimate faster than the car can change speed. The first message
       starts the estimate unlimited.

    Parameters
    ----------
    wheel_speeds : ndarray, shape (4, n_runs, n_msg)
        Measured wheel angular speeds FL, FR, RL, RR, rad/s.
    yaw_rate : ndarray, shape (n_runs, n_msg)
        Measured yaw rate, rad/s (+ counter-clockwise from above).
    steering_wheel_angle : ndarray, shape (n_runs, n_msg)
        Measured steering-wheel angle, rad.
    ax : ndarray, shape (n_runs, n_msg)
        Measured longitudinal specific force, m/s^2.
    throttle : ndarray, shape (n_runs, n_msg)
        Measured throttle opening, 1.
    period_s : float
        Time between messages, s.
    vehicle : VehicleParams
        Wheel radius, tracks, steering ratio and driven axle.

    Returns
    -------
    ndarray, shape (n_runs, n_msg)
        Estimated longitudinal speed at the CoG, m/s.
    """
    v = np.asarray(wheel_speeds, dtype=float) * vehicle.wheel_radius_m
    cos_d = np.cos(steering_wheel_angle / vehicle.steering_ratio)
    half_f = 0.5 * vehicle.track_front_m * yaw_rate * cos_d**2
    half_r = 0.5 * vehicle.track_rear_m * yaw_rate
    corner = np.stack((v[0] * cos_d + half_f, v[1] * cos_d - half_f,
                       v[2] + half_r, v[3] - half_r))
    free = (2, 3) if vehicle.powertrain.driven_axle == "front" else (0, 1)
    driving = 0.5 * (corner[free[0]] + corner[free[1]])
    braking = (ax < ESP_BRAKING_AX_M_S2) & (throttle < ESP_BRAKING_MAX_THROTTLE)
    cand = np.where(braking, corner.max(axis=0), driving)
    step = np.minimum(np.abs(ax) + ESP_SLOPE_MARGIN_M_S2, ESP_MAX_SLOPE_M_S2) * period_s
    # The slope limit is a recursion: loop over messages (50 Hz), vectorized over runs, on
    # time-major copies so each step touches contiguous memory.
    cand_t, step_t = np.ascontiguousarray(cand.T), np.ascontiguousarray(step.T)
    est = np.empty_like(cand_t)
    est[0] = cand_t[0]
    for k in range(1, est.shape[0]):
        np.minimum(np.maximum(cand_t[k], est[k - 1] - step_t[k]), est[k - 1] + step_t[k],
                   out=est[k])
    return est.T.copy()
