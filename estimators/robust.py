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

Both also exist as symbolic CasADi expressions (:func:`gate_symbolic`, :func:`guard_symbolic`)
for the compiled batch paths of the classical estimators; the tests check that the two forms
agree sample by sample. The rejection messages are formatted here once (:meth:`SampleGuard.why`)
for both.
"""

from __future__ import annotations

import math
from collections import Counter
from enum import Enum
from typing import Any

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


#: Largest finite double, for the compiled paths' finiteness test: ``|v| <= FINITE_MAX`` is
#: false for NaN and +-inf (a test that CasADi cannot simplify away).
FINITE_MAX = 1.7976931348623157e308
#: The numeric code of each motion state in the compiled paths.
MOTION_CODE = {Motion.REST: 0.0, Motion.FORWARD: 1.0, Motion.REVERSE: -1.0}
#: Channels of the guard, in the order :class:`SampleGuard` checks them in a sample.
GUARD_CHANNELS = ("vx", "steering_wheel_angle", "ay", "yaw_rate")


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
        self.record(t, channel, why, channel not in self._failing)
        self._failing.add(channel)
        return math.nan

    def record(self, t: float, channel: str, why: str, first: bool) -> None:
        """Count a rejection of ``channel`` at ``t``; ``first`` of a run: also an event."""
        self.rejected[channel] += 1
        if first:
            self.events.append((t, f"{channel} rejected: {why}"))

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

    def restore(self, last_swa: tuple[float, float] | None, failing: set[str]) -> None:
        """Set the guard's memory (last accepted steering, channels failing) after a batch."""
        self._last_swa = last_swa
        self._failing = set(failing)

    @property
    def memory(self) -> tuple[tuple[float, float] | None, frozenset[str]]:
        """(last accepted (t [s], steering angle [rad]) or None, channels in a rejected run)."""
        return self._last_swa, frozenset(self._failing)

    def steering(self, t: float, swa: float) -> float:
        """``swa`` [rad], or NaN if implausible."""
        if swa != swa:
            return swa
        if abs(swa) > self.max_angle:
            return self._reject(t, "steering_wheel_angle", self.why("steering_wheel_angle", swa))
        if self._last_swa is not None:
            t0, swa0 = self._last_swa
            allowed = self.max_rate * (t - t0) + STEERING_JITTER_RAD
            if abs(swa - swa0) > allowed:
                return self._reject(t, "steering_wheel_angle", self.why(
                    "steering_wheel_angle", swa, step=(swa - swa0, t - t0)))
        self._last_swa = (t, swa)
        self._failing.discard("steering_wheel_angle")
        return swa

    def ay(self, t: float, ay: float) -> float:
        """``ay`` [m/s^2], or NaN beyond the friction limit."""
        if ay == ay and abs(ay) > self.ay_limit:
            return self._reject(t, "ay", self.why("ay", ay))
        self._failing.discard("ay")
        return ay

    def yaw_rate(self, t: float, r: float, vx: float) -> float:
        """``r`` [rad/s], or NaN beyond what the friction limit allows at speed ``vx``."""
        if r != r:
            return r
        speed = abs(vx) if vx == vx else 0.0
        limit = self.ay_limit / max(speed, YAW_BOUND_MIN_SPEED_M_S)
        if abs(r) > limit:
            return self._reject(t, "yaw_rate", self.why("yaw_rate", r, limit=limit))
        self._failing.discard("yaw_rate")
        return r

    def vx(self, t: float, vx: float) -> float:
        """``vx`` [m/s], or NaN beyond :data:`MAX_SPEED_M_S`."""
        if vx == vx and abs(vx) > MAX_SPEED_M_S:
            return self._reject(t, "vx", self.why("vx", vx))
        self._failing.discard("vx")
        return vx


# --- symbolic forms, for the compiled batch paths ------------------------------------------
#: Fields a compiled estimator carries for its guard and gate (:func:`guard_symbolic`).
GUARD_CARRY = {"motion": 1, "has_last_swa": 1, "t_last_swa": 1, "last_swa": 1, "failing": 4}
#: Per-sample flags :func:`guard_symbolic` returns (one per :data:`GUARD_CHANNELS` each, then
#: the steering-rate flag and the values the messages need).
GUARD_FLAGS = {"guard_rejected": 4, "guard_first": 4, "swa_rate": 1, "t_last_swa_before": 1,
               "last_swa_before": 1, "yaw_limit": 1}


def all_of(*conds: Any) -> Any:
    """Symbolic logical AND of one or more CasADi conditions."""
    import casadi as ca

    out = conds[0]
    for c in conds[1:]:
        out = ca.logic_and(out, c)
    return out


def gate_symbolic(motion: Any, vx: Any, vx_ok: Any) -> Any:
    """:meth:`MotionGate.update` on a motion code (:data:`MOTION_CODE`), symbolically.

    ``vx`` [m/s] is read only where ``vx_ok`` is 1 (a reading that passed the guard).
    """
    import casadi as ca

    speed = ca.fabs(vx)
    sign = ca.if_else(vx > 0, 1.0, -1.0)
    from_rest = ca.if_else(speed > GO_SPEED_M_S, sign, 0.0)
    # Through zero between two samples without a sample below STOP (a gap): new direction.
    moving = ca.if_else(speed < STOP_SPEED_M_S, 0.0,
                        ca.if_else((vx > 0) != (motion == 1.0), sign, motion))
    return ca.if_else(vx_ok, ca.if_else(motion == 0.0, from_rest, moving), motion)


def guard_symbolic(guard: SampleGuard, carry: dict[str, Any], t: Any, value: dict[str, Any],
                   ok: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """:class:`SampleGuard`'s checks of one sample, symbolically.

    Parameters
    ----------
    guard : SampleGuard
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
    import casadi as ca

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
    # A missing steering angle or yaw rate leaves its run of rejections open; a missing vx or
    # ay closes it (the Python guard returns early only for those two).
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


def guard_carry_of(guard: SampleGuard, gate: MotionGate) -> dict[str, list[float]]:
    """The :data:`GUARD_CARRY` values of a Python guard and gate."""
    last, failing = guard.memory
    return {"motion": [MOTION_CODE[gate.motion]],
            "has_last_swa": [0.0 if last is None else 1.0],
            "t_last_swa": [0.0 if last is None else last[0]],
            "last_swa": [0.0 if last is None else last[1]],
            "failing": [1.0 if c in failing else 0.0 for c in GUARD_CHANNELS]}


def restore_guard(guard: SampleGuard, gate: MotionGate, carry: Any, layout: Any) -> None:
    """Set a Python guard and gate from the :data:`GUARD_CARRY` fields of a flat carry."""
    code = float(carry[layout.index("motion")])
    gate.motion = next(m for m, c in MOTION_CODE.items() if c == code)
    last = None
    if carry[layout.index("has_last_swa")] > 0:
        last = (float(carry[layout.index("t_last_swa")]), float(carry[layout.index("last_swa")]))
    failing = {c for c, f in zip(GUARD_CHANNELS, carry[layout["failing"]], strict=True) if f > 0}
    guard.restore(last, failing)


def replay_guard_events(guard: SampleGuard, t: float, raw: dict[str, float],
                        flags: Any, layout: Any) -> None:
    """Record one sample's guard rejections (counts and events) from its compiled flags.

    ``raw``: channel -> the reading as given; ``flags``: the sample's output row, whose
    :data:`GUARD_FLAGS` fields are at ``layout``'s slices.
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
            guard.record(t, channel, guard.why(channel, raw[channel], step=step, limit=limit),
                         bool(first[i] > 0))
