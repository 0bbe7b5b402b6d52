"""Streams for the robustness tests: rest, launch, stop, reverse, with truth.

The truth of the driving parts is the estimators' own single-track model with the oracle
parameters (``sedan_d_oracle``), integrated at 200 Hz: these tests are about standstill, faults
and noise, not model error, so the model is exact and every error is the estimator's. Sensor
noise and offsets are drawn from a seeded generator.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from estimators.model import N_X, Input, Output, State, single_track

DT = 0.005
VEHICLE = "sedan_d_oracle"


def drive(t: np.ndarray, vx_target: np.ndarray, swa: np.ndarray) -> dict[str, np.ndarray]:
    """Truth of a drive that follows ``vx_target`` [m/s] with steering ``swa`` [rad].

    ``ax`` is a proportional speed controller (bounded to +-3 m/s^2); below 0.05 m/s the car
    stands (no lateral motion).
    """
    model = single_track(VEHICLE)
    fd = model.discrete
    ratio = model.params.steering_ratio
    n = len(t)
    x = np.zeros(N_X)
    out = {k: np.zeros(n) for k in ("vx", "vy", "yaw_rate", "ay", "ax")}
    for k in range(n):
        ax = float(np.clip(2.0 * (vx_target[k] - x[State.VX]), -3.0, 3.0))
        u = np.zeros(2)
        u[Input.ROAD_WHEEL_ANGLE], u[Input.AX] = swa[k] / ratio, ax
        moving = x[State.VX] > 0.05 or vx_target[k] > 0.05
        y = np.asarray(model.h(x, u)).ravel() if moving else np.zeros(3)
        out["vx"][k], out["vy"][k] = x[State.VX], x[State.VY]
        out["yaw_rate"][k], out["ay"][k], out["ax"][k] = x[State.YAW_RATE], y[Output.AY], ax
        if moving:
            x = np.asarray(fd(x, u, DT)).ravel()
        else:
            x[:] = 0.0
    return out


def rest_then_launch(seed: int = 0, rest_s: float = 60.0, drive_s: float = 15.0,
                     ay_offset_m_s2: float = 0.2, idle_ay_std_m_s2: float = 4.0,
                     ay_std_m_s2: float = 0.1, reverse: bool = False) -> pd.DataFrame:
    """``rest_s`` at rest with an idle accelerometer, then a launch to 15 m/s with steering.

    At rest: ay = offset + N(0, idle std) clipped at +-15 m/s^2 (engine vibration), vx wanders
    within +-0.013 m/s, the steering wheel is turned by 0.3 rad (a parked car). Driving: ay
    noise ``ay_std_m_s2`` and the same offset. ``reverse``: 3 s backing out at -1 m/s first.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, rest_s + drive_s, DT)
    n = len(t)
    moving = t >= rest_s
    tau = t - rest_s
    vx_target = np.where(moving, np.minimum(2.0 * tau, 15.0), 0.0)
    swa = np.where(moving & (tau > 2.0), 0.3 + 1.0 * np.sin(2 * np.pi * 0.4 * (tau - 2.0)),
                   0.3)
    if reverse:
        back = (t >= rest_s - 8.0) & (t < rest_s - 3.0)
        vx_target = np.where(back, -1.0, vx_target)
    truth = drive(t, np.maximum(vx_target, 0.0), swa)
    if reverse:  # backing out straight: vx < 0, no lateral motion
        truth["vx"] = np.where(vx_target < 0, vx_target, truth["vx"])
    idle = np.abs(truth["vx"]) < 0.05
    ay_noise = np.where(idle, np.clip(idle_ay_std_m_s2 * rng.standard_normal(n), -15, 15),
                        ay_std_m_s2 * rng.standard_normal(n))
    vx_meas = truth["vx"] + np.where(idle, 0.013 * np.sin(2 * np.pi * 0.05 * t),
                                     0.02 * rng.standard_normal(n))
    return pd.DataFrame({
        "t": t,
        "steering_wheel_angle": swa + 0.001 * rng.standard_normal(n),
        "ax": truth["ax"] + 0.05 * rng.standard_normal(n),
        "ay": truth["ay"] + ay_offset_m_s2 + ay_noise,
        "yaw_rate": truth["yaw_rate"] + 0.003 * rng.standard_normal(n),
        "vx": vx_meas,
        "true_vx": truth["vx"],
        "true_vy": truth["vy"],
        "true_yaw_rate": truth["yaw_rate"],
    })


def weaving(seed: int = 0, duration_s: float = 30.0, ay_std_m_s2: float = 0.1,
            ay_offset_m_s2: float = 0.0, yaw_rate_offset_rad_s: float = 0.0,
            offset_from_s: float = 0.0) -> pd.DataFrame:
    """A drive from 5 to 20 m/s with two-tone steering (up to ~0.3 m/s of vy).

    ``ay_std_m_s2`` is the accelerometer's white noise; the offsets start at
    ``offset_from_s``.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, DT)
    n = len(t)
    target = np.minimum(3.0 * t + 5.0, 20.0)
    swa = 0.6 * np.sin(2 * np.pi * 0.25 * t) + 0.3 * np.sin(2 * np.pi * 0.6 * t)
    truth = drive(t, target, swa)
    on = t >= offset_from_s
    return pd.DataFrame({
        "t": t,
        "steering_wheel_angle": swa + 0.001 * rng.standard_normal(n),
        "ax": truth["ax"] + 0.05 * rng.standard_normal(n),
        "ay": truth["ay"] + ay_std_m_s2 * rng.standard_normal(n) + ay_offset_m_s2 * on,
        "yaw_rate": (truth["yaw_rate"] + 0.003 * rng.standard_normal(n)
                     + yaw_rate_offset_rad_s * on),
        "vx": truth["vx"] + 0.02 * rng.standard_normal(n),
        "true_vx": truth["vx"],
        "true_vy": truth["vy"],
        "true_yaw_rate": truth["yaw_rate"],
    })
