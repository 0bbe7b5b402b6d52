"""Scenario grids: the reference training (J-turn) and test (DLC) grids, the standard
manoeuvres, and small ones.

Seeds: run ``i`` of a grid gets ``base_seed + i``, so a grid is reproducible from one number.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from vehicle import profiles
from vehicle.config import ConfigError
from vehicle.manoeuvres import Scenario
from vehicle.params import VehicleParams, load_vehicle
from vehicle.profiles import steady_state_steering_wheel_angle_rad
from vehicle.simulate import simulate_batch

#: Reference training grid (reference 3.4.1): J-turn hold angles, speeds, friction values.
TRAIN_ANGLES_DEG = (40.0, 60.0, 90.0, 100.0, 120.0)
TRAIN_SPEEDS_KMH = tuple(float(v) for v in range(20, 121, 10))
TRAIN_MU = (0.3, 0.5, 0.85, 1.0)
#: Reference test grid (reference 4): DLC speeds and friction values.
TEST_SPEEDS_KMH = (30.0, 50.0, 70.0)
TEST_MU = (0.3, 0.5, 0.85, 1.0)
JTURN_RATE_DEG_S = 400.0


#: FMVSS 126 slowly increasing steer: 80 km/h, 13.5 deg/s; the 0.3 g angle comes from a linear
#: fit of the steering-wheel angle against ay between 0.1 g and 0.375 g.
SIS_SPEED_KMH = 80.0
SIS_RATE_DEG_S = 13.5
SIS_FIT_G = (0.1, 0.375)


@lru_cache(maxsize=16)
def slowly_increasing_steer_angle_rad(vehicle: VehicleParams, ay_g: float = 0.3,
                                      mu: float = 1.0) -> float:
    """Steering-wheel angle (rad) that gives ``ay_g`` (in g) in the plant's slowly increasing
    steer at 80 km/h (FMVSS 126 S6.3: 13.5 deg/s, a linear fit of angle against ay over
    0.1-0.375 g, evaluated at ``ay_g``). Simulates about 8 s once per vehicle (cached)."""
    s = Scenario(manoeuvre="jturn", speed_kmh=SIS_SPEED_KMH, mu=mu,
                 steering_wheel_angle_deg=120.0, steering_rate_deg_s=SIS_RATE_DEG_S,
                 duration_s=profiles.RUN_IN_S + 6.0)
    res = simulate_batch([s], vehicle)
    sw = res.diagnostics["steering_wheel_angle"][0]
    ay = res.diagnostics["ay_m_s2"][0] / 9.81
    band = (ay >= SIS_FIT_G[0]) & (ay <= SIS_FIT_G[1])
    if band.sum() < 10:
        raise ValueError(f"vehicle: the slowly increasing steer did not reach "
                         f"{SIS_FIT_G[1]} g (peak {ay.max():.3f} g)")
    slope, offset = np.polyfit(ay[band], sw[band], 1)
    return float(slope * ay_g + offset)


def jturn_grid(
    angles_deg=TRAIN_ANGLES_DEG, speeds_kmh=TRAIN_SPEEDS_KMH, mus=TRAIN_MU,
    directions=("left", "right"), base_seed: int = 1000,
) -> list[Scenario]:
    """J-turns over every combination (angle, speed, mu, direction)."""
    out = []
    for a in angles_deg:
        for v in speeds_kmh:
            for m in mus:
                for d in directions:
                    out.append(Scenario(manoeuvre="jturn", speed_kmh=v, mu=m, direction=d,
                                        steering_wheel_angle_deg=a,
                                        steering_rate_deg_s=JTURN_RATE_DEG_S,
                                        seed=base_seed + len(out)))
    return out


def dlc_scenario(speed_kmh: float = 50.0, mu: float = 1.0, seed: int = 0,
                 direction: str = "left_right") -> Scenario:
    """One reference test record: a left ISO 3888-1 DLC followed by a right one."""
    return Scenario(manoeuvre="dlc", speed_kmh=speed_kmh, mu=mu, direction=direction, seed=seed)


def dlc_grid(speeds_kmh=TEST_SPEEDS_KMH, mus=TEST_MU, base_seed: int = 2000) -> list[Scenario]:
    """DLC records over every (mu, speed) cell."""
    out = []
    for m in mus:
        for v in speeds_kmh:
            out.append(dlc_scenario(v, m, seed=base_seed + len(out)))
    return out


def standard_grid(vehicle: VehicleParams | str = "sedan_d", mu: float = 1.0,
                  base_seed: int = 4000) -> list[Scenario]:
    """Each standard manoeuvre once (issue 10 item 2), sized for the given vehicle.

    Sine with dwell at 80 km/h, amplitude 6.5 times the 0.3 g angle of the plant's slowly
    increasing steer (capped at 270 deg, FMVSS 126; simulated once per vehicle); ISO 7401
    step steer at 80 km/h, 400 deg/s to the 4 m/s^2 angle; ISO 7975
    braking at 4 m/s^2 from a 4 m/s^2 steady turn at 80 km/h; a 0.5 Hz slalom at 60 km/h with
    the 4 m/s^2 angle; random filtered steering (std 30 deg, 0.5 Hz) at 60 km/h; launch to
    100 km/h; stop-and-go at 50 km/h; a 3-minute everyday drive up to 90 km/h; ISO 4138
    steady-state circular driving on 40 m, speed raised at 0.2 m/s^2 from 20 to 65 km/h
    (8.1 m/s^2); reversing at 1.5 m/s (5.4 km/h) with the wheel turned 360 deg at 200 deg/s.
    """
    vp = load_vehicle(vehicle) if isinstance(vehicle, str) else vehicle

    def angle_deg(speed_kmh: float, ay: float) -> float:
        return round(math.degrees(steady_state_steering_wheel_angle_rad(vp, speed_kmh / 3.6,
                                                                         ay)), 2)

    a_03g = math.degrees(slowly_increasing_steer_angle_rad(vp))
    sine_dwell_amp = round(min(6.5 * a_03g, 270.0), 2)
    step_angle = angle_deg(80.0, 4.0)
    runs = [
        dict(manoeuvre="sine_dwell", speed_kmh=80.0, steering_wheel_angle_deg=sine_dwell_amp),
        dict(manoeuvre="jturn", speed_kmh=80.0, steering_wheel_angle_deg=step_angle,
             steering_rate_deg_s=400.0, duration_s=8.0),
        dict(manoeuvre="brake_in_turn", speed_kmh=80.0, steering_wheel_angle_deg=step_angle,
             deceleration_m_s2=4.0),
        dict(manoeuvre="slalom", speed_kmh=60.0, steering_wheel_angle_deg=angle_deg(60.0, 4.0),
             frequency_hz=0.5),
        dict(manoeuvre="random_steer", speed_kmh=60.0, steering_wheel_angle_deg=30.0,
             frequency_hz=0.5),
        dict(manoeuvre="launch", speed_kmh=100.0),
        dict(manoeuvre="stop_and_go", speed_kmh=50.0),
        dict(manoeuvre="everyday", speed_kmh=90.0, steering_wheel_angle_deg=90.0),
        dict(manoeuvre="circle", speed_kmh=65.0, radius_m=40.0, speed_ramp_m_s2=0.2),
        dict(manoeuvre="reverse", speed_kmh=5.4, steering_wheel_angle_deg=360.0,
             steering_rate_deg_s=200.0),
    ]
    return [Scenario(mu=mu, seed=base_seed + i, **r) for i, r in enumerate(runs)]


GRIDS = {
    "train": lambda: jturn_grid(),
    "test": lambda: dlc_grid(),
    "train-small": lambda: jturn_grid(angles_deg=(60.0, 120.0), speeds_kmh=(40.0, 80.0),
                                      mus=(0.3, 1.0)),
    "test-small": lambda: dlc_grid(speeds_kmh=(50.0,), mus=(0.5, 1.0)),
    "standard": lambda: standard_grid(),
    # Every manoeuvre once: the standard ones and a reference DLC at 70 km/h.
    "robustness": lambda: standard_grid() + [dlc_scenario(70.0, 1.0, seed=4100)],
    # Two 4-second J-turns: for smoke tests of the tool chain, not for results.
    "smoke": lambda: [
        Scenario(manoeuvre="jturn", speed_kmh=60.0, mu=m, steering_wheel_angle_deg=60.0,
                 steering_rate_deg_s=JTURN_RATE_DEG_S, duration_s=4.0, seed=3000 + i)
        for i, m in enumerate((0.5, 1.0))
    ],
}


def grid(name: str) -> list[Scenario]:
    """A named grid: ``train`` (440 J-turns), ``test`` (12 DLC cells), ``standard`` (each
    standard manoeuvre once), ``robustness`` (those and a DLC), or a small one
    (``train-small``, ``test-small``, ``smoke``)."""
    try:
        return GRIDS[name]()
    except KeyError:
        raise ConfigError(f"grid {name!r} unknown; known grids: {', '.join(GRIDS)}") from None
