"""Standard manoeuvres as open-loop steering and target-speed profiles (issue 10 item 2).

Each profile gives, for the time ``tm`` since the end of the run-in (s), the steering-wheel
angle (rad, before the direction's sign) and the target speed of the driver's speed controller
(m/s). :class:`vehicle.manoeuvres.OpenLoopProgram` evaluates them for a batch.

* ``sine_dwell`` (FMVSS 126 / UN R140): ``A sin(2 pi 0.7 tm)``; at the second peak (-A, at
  0.75 periods) the wheel is held for :data:`DWELL_S`, then the last quarter period brings it
  back to 0, where it stays. ``A`` is a multiple of the angle that gives 0.3 g in a slowly
  increasing steer at 80 km/h, measured in the plant
  (:func:`vehicle.grids.slowly_increasing_steer_angle_rad`). As the standard asks (FMVSS 126
  S7.9, UN R140), the driver releases the throttle when the steering starts
  (:func:`throttle_release_s`): the speed controller's throttle is replaced by 0 from then on
  and no brake is applied, so the car coasts in gear through the manoeuvre. The yaw-rate
  criteria are :func:`sine_dwell_yaw_ratios`.
* ``jturn`` ramped at 200-500 deg/s to the angle for 4 m/s^2 steady state is the ISO 7401 step
  steer (:func:`vehicle.grids.standard_grid`).
* ``slalom``: ``A sin(2 pi f tm)`` for the whole record (a cone slalom driven open loop).
* ``random_steer``: steering noise through a second-order low-pass at ``frequency_hz``,
  scaled to a standard deviation of ``A`` over the manoeuvre; seeded from the run's seed.
* ``stop_and_go``: from rest, cycles of standstill (:data:`STAND_S`), acceleration at
  :data:`ACCEL_M_S2` to the target speed, cruise (:data:`CRUISE_S`), braking at
  :data:`DECEL_M_S2` to rest; straight.
* ``brake_in_turn`` (ISO 7975): ramp to the hold angle ``A`` at ``steering_rate_deg_s``, hold
  for :data:`TURN_SETTLE_S` (steady-state circular driving), then the target speed falls at
  ``deceleration_m_s2`` to rest, the wheel held.
* ``reverse`` (parking): from rest in reverse gear, the target speed falls at
  :data:`REVERSE_ACCEL_M_S2` to ``-speed_kmh`` (at most :data:`REVERSE_MAX_KMH`), runs straight
  for :data:`REVERSE_STRAIGHT_S`, the wheel is turned to ``A`` at ``steering_rate_deg_s`` and
  held for :data:`REVERSE_HOLD_S` (a reversing arc), turned back to 0, straight again for
  :data:`REVERSE_STRAIGHT_S`, braked at :data:`REVERSE_DECEL_M_S2` to rest and held there
  (:data:`STAND_S`). ``direction`` is the steering wheel's side: ``left`` (+) turns the
  front wheels left, so going backwards the car yaws clockwise (r = vx delta / L < 0).
* ``everyday``: minutes of driving from rest: seeded target speeds between 30 % and 100 % of
  ``speed_kmh`` held for 10-30 s, a stop every few segments, and seeded filtered steering
  whose size shrinks with speed (turns at town speed, lane corrections at motorway speed).

Random draws come from ``SeedSequence(seed, spawn_key=(PROFILE_SPAWN_KEY,))``, apart from the
sensor model's streams, so a run's profile is the same in any batch.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from vehicle.driver import understeer_gradient_rad_s2_m

if TYPE_CHECKING:
    from vehicle.params import VehicleParams

SINE_DWELL_FREQUENCY_HZ = 0.7
DWELL_S = 0.5
STAND_S = 3.0
ACCEL_M_S2 = 1.5
DECEL_M_S2 = 2.0
CRUISE_S = 5.0
TURN_SETTLE_S = 4.0
PROFILE_SPAWN_KEY = 2000
#: Grid of the precomputed random profiles (s).
PROFILE_STEP_S = 0.01
#: ``everyday``: speed (m/s) above which the random steering shrinks as 1/v^2, so its lateral
#: acceleration stays about that of a town-speed turn.
EVERYDAY_TURN_SPEED_M_S = 8.0
#: Straight run-in before every manoeuvre starts (s); :mod:`vehicle.manoeuvres` uses this one.
RUN_IN_S = 2.0
#: Target speed (m/s) asked of the speed controller while the car should stand: slightly
#: negative so the controller presses the brake firmly enough to hold the car against the
#: drivetrain's idle creep (the throttle is 0 for any negative error; brakes cannot reverse).
STANDSTILL_TARGET_M_S = -0.5
#: ``reverse``: highest reversing speed (km/h) a scenario may ask for (parking speed), and the
#: profile's ramps and phases (see the module docstring).
REVERSE_MAX_KMH = 10.0
REVERSE_ACCEL_M_S2 = 0.5
REVERSE_DECEL_M_S2 = 1.0
REVERSE_STRAIGHT_S = 1.0
REVERSE_HOLD_S = 6.0


def sine_dwell_period_s() -> float:
    """Length of the sine-with-dwell steer, first steer to back at zero (s)."""
    return 1.0 / SINE_DWELL_FREQUENCY_HZ + DWELL_S


def stop_and_go_cycle_s(speed_m_s: float) -> float:
    """One stop-and-go cycle: stand, accelerate, cruise, brake (s)."""
    return STAND_S + speed_m_s / ACCEL_M_S2 + CRUISE_S + speed_m_s / DECEL_M_S2


def reverse_phases_s(speed_m_s: float | np.ndarray, amplitude_rad: float | np.ndarray,
                     rate_rad_s: float | np.ndarray) -> tuple[np.ndarray, ...]:
    """Ends of the ``reverse`` profile's phases, s after the run-in: (at speed, steering
    starts, steering held, steering back, steering at 0, braking starts, at rest)."""
    at_speed = np.asarray(speed_m_s) / REVERSE_ACCEL_M_S2
    steer = at_speed + REVERSE_STRAIGHT_S
    ramp = np.asarray(amplitude_rad) / np.asarray(rate_rad_s)
    held = steer + ramp
    back = held + REVERSE_HOLD_S
    straight = back + ramp
    brake = straight + REVERSE_STRAIGHT_S
    rest = brake + np.asarray(speed_m_s) / REVERSE_DECEL_M_S2
    return at_speed, steer, held, back, straight, brake, rest


def reverse_steer(tm: float, amplitude_rad: np.ndarray, rate_rad_s: np.ndarray,
                  speed_m_s: np.ndarray) -> np.ndarray:
    """``reverse``: steering-wheel angle (rad, before the direction's sign) at ``tm`` s after
    the run-in, for reversing at ``speed_m_s`` (m/s, > 0) with the wheel turned to
    ``amplitude_rad`` at ``rate_rad_s``."""
    _, steer, held, back, straight, _, _ = reverse_phases_s(speed_m_s, amplitude_rad,
                                                            rate_rad_s)
    up = np.minimum(rate_rad_s * np.maximum(tm - steer, 0.0), amplitude_rad)
    down = np.maximum(amplitude_rad - rate_rad_s * np.maximum(tm - back, 0.0), 0.0)
    return np.where(tm < back, up, np.where(tm < straight, down, 0.0))


def reverse_target(tm: float, amplitude_rad: np.ndarray, rate_rad_s: np.ndarray,
                   speed_m_s: np.ndarray) -> np.ndarray:
    """``reverse``: the speed controller's target (m/s, signed: negative backwards) at ``tm``
    s after the run-in; at rest (before the start and after the stop) the standstill target
    against the reverse gear, ``-STANDSTILL_TARGET_M_S``, which holds the car on the brake."""
    _, _, _, _, _, brake, _ = reverse_phases_s(speed_m_s, amplitude_rad, rate_rad_s)
    speed = np.where(tm < brake, np.minimum(REVERSE_ACCEL_M_S2 * tm, speed_m_s),
                     speed_m_s - REVERSE_DECEL_M_S2 * (tm - brake))
    return np.where(speed > 0, -speed, -STANDSTILL_TARGET_M_S)


def throttle_release_s(manoeuvre: str) -> float:
    """Time (s, from the record's start) from which the driver keeps the throttle closed:
    the steering start of a sine with dwell (FMVSS 126 S7.9, UN R140); never (inf) for the
    other manoeuvres, whose speed controller works throughout."""
    return RUN_IN_S if manoeuvre == "sine_dwell" else math.inf


def steady_state_steering_wheel_angle_rad(vehicle: VehicleParams, speed_m_s: float,
                                          ay_m_s2: float) -> float:
    """Steering-wheel angle (rad) for a steady lateral acceleration ``ay_m_s2`` at
    ``speed_m_s`` on the linear single-track model: ``i_s (L + K v^2) ay / v^2`` (``K`` from
    :func:`vehicle.driver.understeer_gradient_rad_s2_m`, static axle stiffnesses). The plant
    understeers more (sedan_d at 80 km/h: K 1.25e-3 rad/(m/s^2) at 0.6 m/s^2 against 1.13e-3
    from the formula, growing with ay), so for the sine with dwell the grid measures the angle
    in the plant instead (:func:`vehicle.grids.slowly_increasing_steer_angle_rad`)."""
    v = float(speed_m_s)
    if not v > 0:
        raise ValueError(f"speed_m_s: expected > 0 [m/s], got {speed_m_s}")
    k = understeer_gradient_rad_s2_m(vehicle)
    return vehicle.steering_ratio * (vehicle.wheelbase_m + k * v * v) * ay_m_s2 / (v * v)


def sine_dwell_steer(tm: np.ndarray | float, amplitude: np.ndarray | float) -> np.ndarray:
    """Sine-with-dwell steering (rad) at ``tm`` seconds after its start."""
    tm = np.asarray(tm, dtype=float)
    p = 1.0 / SINE_DWELL_FREQUENCY_HZ
    w = 2 * np.pi * SINE_DWELL_FREQUENCY_HZ
    first = np.sin(w * np.minimum(tm, 0.75 * p))
    last = np.sin(w * np.clip(tm - DWELL_S, 0.75 * p, p))
    shape = np.where(tm < 0.75 * p, first, np.where(tm < 0.75 * p + DWELL_S, -1.0, last))
    return np.where(tm >= p + DWELL_S, 0.0, amplitude * shape)


def sine_dwell_yaw_ratios(t: np.ndarray, yaw_rate: np.ndarray, steer_start_s: float
                          ) -> tuple[float, float]:
    """FMVSS 126 lateral-stability ratios of a sine-with-dwell record.

    The yaw rate 1.0 s and 1.75 s after the steering input ends, each over the first peak of
    the yaw rate after the steering changes sign (the peak of the second lobe's direction, at
    or after ``steer_start_s + 0.5 / 0.7`` s). Pass: <= 0.35 and <= 0.20.

    Parameters
    ----------
    t : ndarray
        Times (s), increasing.
    yaw_rate : ndarray
        Yaw rate (rad/s) at ``t``.
    steer_start_s : float
        Time the sine-with-dwell steer began (s).
    """
    t = np.asarray(t, dtype=float)
    r = np.asarray(yaw_rate, dtype=float)
    sign_change = steer_start_s + 0.5 / SINE_DWELL_FREQUENCY_HZ
    end = steer_start_s + sine_dwell_period_s()
    if t[-1] < end + 1.75:
        raise ValueError(f"t: the record must reach {end + 1.75:.3f} s (1.75 s after the steer "
                         f"ends), got {t[-1]:.3f} s")
    after = t >= sign_change
    first = r[(t >= steer_start_s) & (t < sign_change)]
    lobe = -np.sign(first[np.argmax(np.abs(first))])  # direction of the second lobe
    peak = lobe * np.max(lobe * r[after])
    if not lobe * peak > 0:
        raise ValueError("yaw_rate: no yaw response in the second lobe's direction")
    at = np.interp([end + 1.0, end + 1.75], t, r)
    return float(at[0] / peak), float(at[1] / peak)


def _rng(seed: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(
        np.random.SeedSequence(int(seed), spawn_key=(PROFILE_SPAWN_KEY,))))


def _lowpass2(z: np.ndarray, corner_hz: float, dt: float) -> np.ndarray:
    """Two cascaded first-order low-passes at ``corner_hz`` (zero initial state)."""
    from scipy.signal import lfilter

    a = math.exp(-2 * math.pi * corner_hz * dt)
    return lfilter([1 - a], [1, -a], lfilter([1 - a], [1, -a], z))


def random_steer_profile(seed: int, duration_s: float, std_rad: float, corner_hz: float
                         ) -> np.ndarray:
    """Seeded filtered steering (rad) on a :data:`PROFILE_STEP_S` grid, std exactly
    ``std_rad``, mean zero."""
    n = int(math.ceil(duration_s / PROFILE_STEP_S)) + 2
    w = _lowpass2(_rng(seed).standard_normal(n + 500), corner_hz, PROFILE_STEP_S)[500:]
    w = w - w.mean()
    return std_rad * w / w.std()


def stop_and_go_target(tm: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Target speed (m/s) of the stop-and-go cycle at ``tm`` (s)."""
    cyc = STAND_S + v / ACCEL_M_S2 + CRUISE_S + v / DECEL_M_S2
    u = np.mod(tm, cyc)
    t_acc = STAND_S
    t_cru = t_acc + v / ACCEL_M_S2
    t_dec = t_cru + CRUISE_S
    target = np.where(u < t_cru, ACCEL_M_S2 * (u - t_acc),
                      np.where(u < t_dec, v, v - DECEL_M_S2 * (u - t_dec)))
    return np.where(target > 0, target, STANDSTILL_TARGET_M_S)


def everyday_profiles(seed: int, duration_s: float, v_max: float, steer_std_rad: float,
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(steering rad, target speed m/s) of an everyday drive on a :data:`PROFILE_STEP_S`
    grid. Speed: segments of 10-30 s at uniform 30-100 % of ``v_max``, ramped at
    :data:`ACCEL_M_S2` / :data:`DECEL_M_S2`; after each segment a stop of :data:`STAND_S` with
    probability 1/3. Steering: filtered noise (0.15 Hz) of std ``steer_std_rad`` at or below
    :data:`EVERYDAY_TURN_SPEED_M_S`, shrinking as 1/v^2 above it."""
    rng = _rng(seed)
    n = int(math.ceil(duration_s / PROFILE_STEP_S)) + 2
    plan = np.zeros(n)
    k = int(STAND_S / PROFILE_STEP_S)  # start at rest
    while k < n:
        seg = int(rng.uniform(10.0, 30.0) / PROFILE_STEP_S)
        plan[k:k + seg] = rng.uniform(0.3, 1.0) * v_max
        k += seg
        if rng.random() < 1 / 3:
            k += int(STAND_S / PROFILE_STEP_S)  # stays 0
    # Ramp-limit the plan so the driver accelerates and brakes like a person.
    target = np.empty(n)
    v = 0.0
    for i in range(n):
        v = min(max(plan[i], v - DECEL_M_S2 * PROFILE_STEP_S), v + ACCEL_M_S2 * PROFILE_STEP_S)
        target[i] = v
    noise = _lowpass2(rng.standard_normal(n + 500), 0.15, PROFILE_STEP_S)[500:]
    noise = noise / noise.std()
    scale = np.minimum(1.0, (EVERYDAY_TURN_SPEED_M_S / np.maximum(target, 1e-3)) ** 2)
    steer = steer_std_rad * noise * scale * (target > 0.5)
    return steer, np.where(target > 0, target, STANDSTILL_TARGET_M_S)
