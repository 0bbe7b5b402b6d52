"""What every estimator does with real driving: input plausibility and standstill.

One shared module, so that every estimator rejects the same samples and treats rest the same:

* :class:`SampleGuard` checks each sample against the vehicle's physics and returns the channels
  that fail as missing (NaN): a steering-wheel angle beyond ``max_steering_wheel_angle_rad``, a
  steering rate beyond ``max_steering_rate_rad_s`` (against the last accepted angle, so a
  genuine step is accepted again once the rate allows it), a lateral acceleration beyond the
  friction limit ``FRICTION_MARGIN x peak_friction x g``, a yaw rate beyond what that
  acceleration allows at the current speed (``|r| <= margin mu g / max(|vx|, 2 m/s)``), a speed
  beyond ``MAX_SPEED_M_S``. A logger that writes 27,900 deg of steering on a few samples is thus
  "no steering measurement" on those samples; it never enters a model.
* :class:`MotionGate` tells rest, forward driving and reversing apart from ``vx`` with
  hysteresis. At rest and in reverse the lateral states are not integrated: ``vy`` is pulled to
  zero (:data:`REST_VY_TIME_CONSTANT_S`), which is what a car at rest does, while the idle
  accelerometer (4 m/s^2 of engine vibration, peaks of 15 m/s^2) would send any integrator
  away. Reversing is gated, not modelled: the single-track model's slip angles assume forward
  travel, reversing happens at parking speeds where |vy| is small, and the estimate resumes
  continuously from ~0 when forward driving resumes.
"""

from __future__ import annotations

import math
from collections import Counter
from enum import Enum

from estimators.params import G_M_S2, SingleTrackParams

#: Speeds [m/s] of the standstill hysteresis: at rest below STOP, moving again above GO. The ESP
#: speed of a car at rest wanders by about +-0.013 m/s; walking pace is 1.4 m/s.
STOP_SPEED_M_S = 0.3
GO_SPEED_M_S = 0.5
#: Time constant [s] with which vy is pulled to zero at rest or in reverse.
REST_VY_TIME_CONSTANT_S = 0.2
#: Margin [1] on the friction limit before |ay| or |yaw rate| is called implausible.
FRICTION_MARGIN = 1.5
#: Speed [m/s] below which the yaw-rate bound stops growing as 1/|vx|.
YAW_BOUND_MIN_SPEED_M_S = 2.0
#: Peak friction [1] assumed by :meth:`SampleGuard.generic`.
GENERIC_PEAK_FRICTION = 1.2
#: Largest plausible |vx| [m/s] (360 km/h).
MAX_SPEED_M_S = 100.0
#: Steering change [rad] always accepted between two samples (quantisation and noise).
STEERING_JITTER_RAD = 0.01


class Motion(Enum):
    """What the car is doing, as far as the estimators care."""

    REST = "rest"
    FORWARD = "forward"
    REVERSE = "reverse"


class MotionGate:
    """Rest / forward / reverse from the measured ``vx``, with hysteresis.

    Starts at rest; a missing ``vx`` keeps the last state.
    """

    def __init__(self) -> None:
        self.motion = Motion.REST

    def update(self, vx: float) -> Motion:
        """The motion state after a ``vx`` reading [m/s] (NaN: no reading)."""
        if vx == vx:
            speed = abs(vx)
            if self.motion is Motion.REST:
                if speed > GO_SPEED_M_S:
                    self.motion = Motion.FORWARD if vx > 0 else Motion.REVERSE
            elif speed < STOP_SPEED_M_S:
                self.motion = Motion.REST
            elif (vx > 0) != (self.motion is Motion.FORWARD):
                # Through zero between two samples without a sample below STOP (a gap).
                self.motion = Motion.FORWARD if vx > 0 else Motion.REVERSE
        return self.motion


def rest_decay(dt: float) -> float:
    """Factor [1] by which vy shrinks over ``dt`` [s] at rest."""
    return math.exp(-dt / REST_VY_TIME_CONSTANT_S)


class SampleGuard:
    """Plausibility check of one sample against the vehicle's physics.

    Parameters
    ----------
    max_steering_wheel_angle_rad, max_steering_rate_rad_s : float
        Steering limits [rad, rad/s] (:class:`estimators.params.SingleTrackParams`).
    peak_friction : float
        Tyres' peak friction coefficient [1] on a dry road.

    Attributes
    ----------
    rejected : Counter
        Channel name -> number of samples rejected.
    events : list of (float, str)
        ``(t, reason)`` at the start of every run of rejected samples of a channel.
    """

    def __init__(self, max_steering_wheel_angle_rad: float, max_steering_rate_rad_s: float,
                 peak_friction: float) -> None:
        self.max_angle = max_steering_wheel_angle_rad
        self.max_rate = max_steering_rate_rad_s
        self.ay_limit = FRICTION_MARGIN * peak_friction * G_M_S2
        self.rejected: Counter[str] = Counter()
        self.events: list[tuple[float, str]] = []
        self._last_swa: tuple[float, float] | None = None  # (t, angle) last accepted
        self._failing: set[str] = set()

    @classmethod
    def for_vehicle(cls, vehicle: SingleTrackParams) -> SampleGuard:
        """The guard with a vehicle's steering limits and tyre friction."""
        return cls(vehicle.max_steering_wheel_angle_rad, vehicle.max_steering_rate_rad_s,
                   vehicle.peak_friction)

    @classmethod
    def generic(cls) -> SampleGuard:
        """Limits that hold for any road car, for estimators without vehicle parameters.

        Peak friction 1.2 (road tyres on a dry road stay below it); steering limits of
        :class:`estimators.params.SingleTrackParams`' defaults (720 deg, 2000 deg/s).
        """
        return cls(math.radians(720.0), math.radians(2000.0), GENERIC_PEAK_FRICTION)

    def _reject(self, t: float, channel: str, why: str) -> float:
        self.rejected[channel] += 1
        if channel not in self._failing:
            self._failing.add(channel)
            self.events.append((t, f"{channel} rejected: {why}"))
        return math.nan

    def steering(self, t: float, swa: float) -> float:
        """``swa`` [rad], or NaN if implausible."""
        if swa != swa:
            return swa
        if abs(swa) > self.max_angle:
            return self._reject(t, "steering_wheel_angle",
                                f"|{swa:.4g}| rad > {self.max_angle:.4g} rad")
        if self._last_swa is not None:
            t0, swa0 = self._last_swa
            allowed = self.max_rate * (t - t0) + STEERING_JITTER_RAD
            if abs(swa - swa0) > allowed:
                return self._reject(t, "steering_wheel_angle",
                                    f"rate: step {swa - swa0:.4g} rad in {t - t0:.4g} s")
        self._last_swa = (t, swa)
        self._failing.discard("steering_wheel_angle")
        return swa

    def ay(self, t: float, ay: float) -> float:
        """``ay`` [m/s^2], or NaN beyond the friction limit."""
        if ay == ay and abs(ay) > self.ay_limit:
            return self._reject(t, "ay", f"|{ay:.4g}| m/s^2 > {self.ay_limit:.4g} m/s^2")
        self._failing.discard("ay")
        return ay

    def yaw_rate(self, t: float, r: float, vx: float) -> float:
        """``r`` [rad/s], or NaN beyond what the friction limit allows at speed ``vx``."""
        if r != r:
            return r
        speed = abs(vx) if vx == vx else 0.0
        limit = self.ay_limit / max(speed, YAW_BOUND_MIN_SPEED_M_S)
        if abs(r) > limit:
            return self._reject(t, "yaw_rate", f"|{r:.4g}| rad/s > {limit:.4g} rad/s")
        self._failing.discard("yaw_rate")
        return r

    def vx(self, t: float, vx: float) -> float:
        """``vx`` [m/s], or NaN beyond :data:`MAX_SPEED_M_S`."""
        if vx == vx and abs(vx) > MAX_SPEED_M_S:
            return self._reject(t, "vx", f"|{vx:.4g}| m/s > {MAX_SPEED_M_S} m/s")
        self._failing.discard("vx")
        return vx
