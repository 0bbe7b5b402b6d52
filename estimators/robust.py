"""What every estimator does with real driving: input plausibility and standstill.

One shared module, so that every estimator rejects the same samples and treats rest the same.
Both are symbolic CasADi expressions, part of each estimator's one compiled step
(:mod:`estimators.scan`):

* :func:`guard_symbolic` checks each sample against the vehicle's physics
  (:class:`GuardLimits`) and passes the channels that fail as missing: a steering-wheel angle
  beyond ``max_steering_wheel_angle_rad``, a steering rate beyond ``max_steering_rate_rad_s``
  (against the last accepted angle, so a genuine step is accepted again once the rate allows
  it), a lateral acceleration beyond the friction limit ``FRICTION_MARGIN x peak_friction x g``,
  a yaw rate beyond what that acceleration allows at the current speed
  (``|r| <= margin mu g / max(|vx|, 2 m/s)``), a speed beyond ``MAX_SPEED_M_S``. A logger that
  writes 27,900 deg of steering on a few samples is thus "no steering measurement" on those
  samples; it never enters a model.
* :func:`gate_symbolic` tells rest, forward driving and reversing apart from ``vx`` with
  hysteresis. At rest and in reverse the lateral states are not integrated: ``vy`` is pulled to
  zero (:data:`REST_VY_TIME_CONSTANT_S`), which is what a car at rest does, while the idle
  accelerometer (4 m/s^2 of engine vibration, peaks of 15 m/s^2) would send any integrator
  away. Reversing is gated, not modelled: the single-track model's slip angles assume forward
  travel, reversing happens at parking speeds where |vy| is small, and the estimate resumes
  continuously from ~0 when forward driving resumes.

The rejection messages are formatted here once (:meth:`GuardLimits.why`,
:func:`record_guard_events`) from the flags the compiled step returns.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from enum import Enum
from typing import Any

import casadi as ca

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
#: Peak friction [1] assumed by :meth:`GuardLimits.generic`.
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


#: Largest finite double, for the compiled paths' finiteness test: ``|v| <= FINITE_MAX`` is
#: false for NaN and +-inf (a test that CasADi cannot simplify away).
FINITE_MAX = 1.7976931348623157e308
#: The numeric code of each motion state in the compiled paths.
MOTION_CODE = {Motion.REST: 0.0, Motion.FORWARD: 1.0, Motion.REVERSE: -1.0}
#: Channels of the guard, in the order :func:`guard_symbolic` checks them in a sample.
GUARD_CHANNELS = ("vx", "steering_wheel_angle", "ay", "yaw_rate")


@dataclass(frozen=True)
class GuardLimits:
    """The plausibility limits of one vehicle, and the reasons a rejection is given.

    Parameters
    ----------
    max_angle : float
        Largest plausible |steering-wheel angle| [rad].
    max_rate : float
        Largest plausible steering-wheel rate [rad/s].
    ay_limit : float
        Largest plausible |ay| [m/s^2]: ``FRICTION_MARGIN x peak friction x g``.
    """

    max_angle: float
    max_rate: float
    ay_limit: float

    @classmethod
    def for_vehicle(cls, vehicle: SingleTrackParams) -> GuardLimits:
        """The limits of a vehicle's steering and tyre friction."""
        return cls(vehicle.max_steering_wheel_angle_rad, vehicle.max_steering_rate_rad_s,
                   FRICTION_MARGIN * vehicle.peak_friction * G_M_S2)

    @classmethod
    def generic(cls) -> GuardLimits:
        """Limits that hold for any road car, for estimators without vehicle parameters.

        Peak friction 1.2 (road tyres on a dry road stay below it); steering limits of
        :class:`estimators.params.SingleTrackParams`' defaults (720 deg, 2000 deg/s).
        """
        return cls(math.radians(720.0), math.radians(2000.0),
                   FRICTION_MARGIN * GENERIC_PEAK_FRICTION * G_M_S2)

    def why(self, channel: str, value: float, *, step: tuple[float, float] | None = None,
            limit: float = math.nan) -> str:
        """The reason a rejection of ``value`` on ``channel`` is given.

        ``step`` = (angle change [rad], time [s]) for a steering-rate rejection; ``limit`` the
        yaw-rate bound [rad/s] at the current speed.
        """
        if channel == "steering_wheel_angle":
            if step is not None:
                return f"rate: step {step[0]:.4g} rad in {step[1]:.4g} s"
            return f"|{value:.4g}| rad > {self.max_angle:.4g} rad"
        if channel == "ay":
            return f"|{value:.4g}| m/s^2 > {self.ay_limit:.4g} m/s^2"
        if channel == "yaw_rate":
            return f"|{value:.4g}| rad/s > {limit:.4g} rad/s"
        return f"|{value:.4g}| m/s > {MAX_SPEED_M_S} m/s"


# --- the symbolic guard and gate ---------------------------------------------------------
#: Fields a compiled estimator carries for its guard and gate (:func:`guard_symbolic`).
GUARD_CARRY = {"motion": 1, "has_last_swa": 1, "t_last_swa": 1, "last_swa": 1, "failing": 4}
#: Per-sample flags :func:`guard_symbolic` returns (one per :data:`GUARD_CHANNELS` each, then
#: the steering-rate flag and the values the messages need).
GUARD_FLAGS = {"guard_rejected": 4, "guard_first": 4, "swa_rate": 1, "t_last_swa_before": 1,
               "last_swa_before": 1, "yaw_limit": 1}


def all_of(*conds: Any) -> Any:
    """Symbolic logical AND of one or more CasADi conditions."""
    out = conds[0]
    for c in conds[1:]:
        out = ca.logic_and(out, c)
    return out


def gate_symbolic(motion: Any, vx: Any, vx_ok: Any) -> Any:
    """The motion state after a ``vx`` reading, on a motion code (:data:`MOTION_CODE`).

    Rest / forward / reverse with hysteresis: at rest until ``|vx| > GO_SPEED_M_S``, moving
    until ``|vx| < STOP_SPEED_M_S``; a missing reading keeps the last state.

    ``vx`` [m/s] is read only where ``vx_ok`` is 1 (a reading that passed the guard).
    """
    speed = ca.fabs(vx)
    sign = ca.if_else(vx > 0, 1.0, -1.0)
    from_rest = ca.if_else(speed > GO_SPEED_M_S, sign, 0.0)
    # Through zero between two samples without a sample below STOP (a gap): new direction.
    moving = ca.if_else(speed < STOP_SPEED_M_S, 0.0,
                        ca.if_else((vx > 0) != (motion == 1.0), sign, motion))
    return ca.if_else(vx_ok, ca.if_else(motion == 0.0, from_rest, moving), motion)


def guard_symbolic(guard: GuardLimits | Any, carry: dict[str, Any], t: Any, value: dict[str, Any],
                   ok: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The plausibility checks of one sample, symbolically (see the module docstring).

    Parameters
    ----------
    guard : GuardLimits or namespace
        The limits: its ``max_angle``, ``max_rate`` and ``ay_limit`` (numbers, constants of
        the graph, or symbols, inputs of it).
    carry : dict
        The :data:`GUARD_CARRY` fields before the sample (``failing`` in
        :data:`GUARD_CHANNELS` order).
    t : SX
        Time stamp [s].
    value, ok : dict
        Channel -> reading (finite; any value where not ok) and 1 where it is a reading.

    Returns
    -------
    passed : dict
        Channel -> 1 where the reading is a reading that passed.
    carry_next : dict
        The guard's fields after the sample (``motion`` untouched).
    flags : dict
        The :data:`GUARD_FLAGS` of the sample.
    """
    failing = [carry["failing"][i] for i in range(4)]
    vx, swa, ay, r = (value[c] for c in GUARD_CHANNELS)
    vx_in, swa_in, ay_in, r_in = (ok[c] for c in GUARD_CHANNELS)
    rej_vx = ca.logic_and(vx_in, ca.fabs(vx) > MAX_SPEED_M_S)
    vx_ok = ca.logic_and(vx_in, ca.logic_not(rej_vx))
    rej_angle = ca.logic_and(swa_in, ca.fabs(swa) > guard.max_angle)
    allowed = guard.max_rate * (t - carry["t_last_swa"]) + STEERING_JITTER_RAD
    rej_rate = ca.logic_and(ca.logic_and(swa_in, ca.logic_not(rej_angle)), ca.logic_and(
        carry["has_last_swa"], ca.fabs(swa - carry["last_swa"]) > allowed))
    rej_swa = ca.logic_or(rej_angle, rej_rate)
    swa_ok = ca.logic_and(swa_in, ca.logic_not(rej_swa))
    rej_ay = ca.logic_and(ay_in, ca.fabs(ay) > guard.ay_limit)
    speed = ca.if_else(vx_ok, ca.fabs(vx), 0.0)
    limit = guard.ay_limit / ca.fmax(speed, YAW_BOUND_MIN_SPEED_M_S)
    rej_r = ca.logic_and(r_in, ca.fabs(r) > limit)
    rejected = [rej_vx, rej_swa, rej_ay, rej_r]
    # A missing steering angle or yaw rate leaves its run of rejections open (a dropout inside
    # a glitch is still the glitch); a missing vx or ay closes it.
    failing_next = [rej_vx, ca.if_else(swa_in, rej_swa, failing[1]), rej_ay,
                    ca.if_else(r_in, rej_r, failing[3])]
    first = [ca.logic_and(rej, ca.logic_not(f)) for rej, f in zip(rejected, failing,
                                                                  strict=True)]
    passed = {"vx": vx_ok, "steering_wheel_angle": swa_ok,
              "ay": ca.logic_and(ay_in, ca.logic_not(rej_ay)),
              "yaw_rate": ca.logic_and(r_in, ca.logic_not(rej_r))}
    carry_next = {
        "motion": carry["motion"],
        "has_last_swa": ca.logic_or(carry["has_last_swa"], swa_ok),
        "t_last_swa": ca.if_else(swa_ok, t, carry["t_last_swa"]),
        "last_swa": ca.if_else(swa_ok, swa, carry["last_swa"]),
        "failing": ca.vertcat(*failing_next),
    }
    flags = {"guard_rejected": ca.vertcat(*rejected), "guard_first": ca.vertcat(*first),
             "swa_rate": rej_rate, "t_last_swa_before": carry["t_last_swa"],
             "last_swa_before": carry["last_swa"], "yaw_limit": limit}
    return passed, carry_next, flags


#: The :data:`GUARD_CARRY` values at a stream's start: at rest, no steering accepted yet, no
#: channel in a run of rejections.
GUARD_START = {"motion": MOTION_CODE[Motion.REST], "has_last_swa": 0.0, "t_last_swa": 0.0,
               "last_swa": 0.0, "failing": (0.0, 0.0, 0.0, 0.0)}


def record_guard_events(limits: GuardLimits, events: list[tuple[float, str]],
                        rejected: Counter[str], t: float, raw: dict[str, float], flags: Any,
                        layout: Any) -> None:
    """Record one sample's guard rejections (counts and events) from its compiled flags.

    ``raw``: channel -> the reading as given; ``flags``: the sample's output row, whose
    :data:`GUARD_FLAGS` fields are at ``layout``'s slices. A rejection is counted in
    ``rejected``; the first of a run of rejections of a channel is also an event.
    """
    rej = flags[layout["guard_rejected"]]
    first = flags[layout["guard_first"]]
    for i, channel in enumerate(GUARD_CHANNELS):
        if rej[i] > 0:
            step = None
            limit = math.nan
            if channel == "steering_wheel_angle" and flags[layout.index("swa_rate")] > 0:
                step = (raw[channel] - float(flags[layout.index("last_swa_before")]),
                        t - float(flags[layout.index("t_last_swa_before")]))
            if channel == "yaw_rate":
                limit = float(flags[layout.index("yaw_limit")])
            rejected[channel] += 1
            if first[i] > 0:
                events.append((t, f"{channel} rejected: "
                                  f"{limits.why(channel, raw[channel], step=step, limit=limit)}"))


def guard_flagged(flags: dict[str, Any]) -> Any:
    """Symbolic: 1 where the guard rejected any channel of the sample."""
    rej = flags["guard_rejected"]
    return ca.logic_or(ca.logic_or(rej[0], rej[1]), ca.logic_or(rej[2], rej[3]))
