"""The symbolic guard and motion gate decide as their specification, sample by sample, on random
readings that cross every threshold.

The specification is written here, in plain Python (a test oracle: the per-sample rules of
:mod:`estimators.robust`'s docstring, one branch per rule), independent of the CasADi form the
estimators compile.
"""

from __future__ import annotations

import math
from collections import Counter

import casadi as ca
import numpy as np

from estimators.codegen import Layout
from estimators.params import G_M_S2
from estimators.robust import (
    FRICTION_MARGIN,
    GENERIC_PEAK_FRICTION,
    GO_SPEED_M_S,
    GUARD_CARRY,
    GUARD_CHANNELS,
    GUARD_FLAGS,
    MAX_SPEED_M_S,
    MOTION_CODE,
    STEERING_JITTER_RAD,
    STOP_SPEED_M_S,
    YAW_BOUND_MIN_SPEED_M_S,
    GuardLimits,
    Motion,
    gate_symbolic,
    guard_symbolic,
)

CARRY = Layout(GUARD_CARRY)
FLAGS = Layout(GUARD_FLAGS)


# --- the specification (test oracle) -------------------------------------------------------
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

    def why(self, channel: str, value: float, **kw) -> str:
        # The messages are not under test here (only the decisions): the toolkit's own text.
        return GuardLimits(self.max_angle, self.max_rate, self.ay_limit).why(channel, value, **kw)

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




def guard_carry_of(guard: SampleGuard, gate: MotionGate) -> dict[str, list[float]]:
    last, failing = guard.memory
    return {"motion": [MOTION_CODE[gate.motion]],
            "has_last_swa": [0.0 if last is None else 1.0],
            "t_last_swa": [0.0 if last is None else last[0]],
            "last_swa": [0.0 if last is None else last[1]],
            "failing": [1.0 if c in failing else 0.0 for c in GUARD_CHANNELS]}


def symbolic_step(guard: GuardLimits) -> ca.Function:
    carry, t = CARRY.symbol("carry"), ca.SX.sym("t")
    value, ok = ca.SX.sym("value", 4), ca.SX.sym("ok", 4)
    c = CARRY.split(carry)
    v = {ch: value[i] for i, ch in enumerate(GUARD_CHANNELS)}
    o = {ch: ok[i] for i, ch in enumerate(GUARD_CHANNELS)}
    passed, nxt, flags = guard_symbolic(guard, c, t, v, o)
    nxt["motion"] = gate_symbolic(c["motion"], v["vx"], passed["vx"])
    return ca.Function("g", [carry, t, value, ok],
                       [CARRY.join(nxt), ca.vertcat(*[passed[ch] for ch in GUARD_CHANNELS]),
                        FLAGS.join(flags)])


def readings(n: int, seed: int) -> np.ndarray:
    """vx, steering, ay, yaw rate: around every threshold, with NaN and implausible values."""
    rng = np.random.default_rng(seed)
    vx = rng.choice([0.0, 0.2, 0.4, 0.6, -0.6, -0.4, 1.0, -2.0, 5.0, 150.0, np.nan], size=n)
    swa = np.cumsum(rng.normal(0.0, 0.02, n)) + rng.choice([0.0, 0.0, 0.0, 1.0, 20.0], n)
    swa[rng.random(n) < 0.1] = np.nan
    ay = rng.normal(0.0, 12.0, n)
    ay[rng.random(n) < 0.1] = np.nan
    r = rng.normal(0.0, 2.0, n)
    r[rng.random(n) < 0.1] = np.nan
    return np.column_stack([vx, swa, ay, r])


def test_symbolic_guard_and_gate_decide_as_python():
    guard = SampleGuard.generic()
    fn = symbolic_step(GuardLimits.generic())
    assert GuardLimits.generic().ay_limit == guard.ay_limit
    gate = MotionGate()
    carry = np.concatenate([np.asarray(v, float) for v in guard_carry_of(guard, gate).values()])
    z = readings(600, seed=3)
    seen_motion, n_rejected = set(), 0
    for k, (vx, swa, ay, r) in enumerate(z):
        t = 0.005 * k
        ok = np.isfinite(z[k])
        carry_next, passed, flags = (np.asarray(a).ravel() for a in fn(
            carry, t, np.where(ok, z[k], 0.0), ok.astype(float)))
        before = len(guard.events)
        vx_g = guard.vx(t, vx)
        py = [vx_g, guard.steering(t, swa), guard.ay(t, ay), guard.yaw_rate(t, r, vx_g)]
        gate.update(vx_g)
        np.testing.assert_array_equal(passed, [0.0 if math.isnan(v) else 1.0 for v in py])
        assert int(flags[FLAGS["guard_first"]].sum()) == len(guard.events) - before
        n_rejected += int(flags[FLAGS["guard_rejected"]].sum())
        assert carry_next[CARRY.index("motion")] == MOTION_CODE[gate.motion]
        seen_motion.add(gate.motion)
        np.testing.assert_array_equal(
            carry_next, np.concatenate([np.asarray(v, float)
                                        for v in guard_carry_of(guard, gate).values()]))
        carry = carry_next
    assert n_rejected == sum(guard.rejected.values()) > 0
    assert len(seen_motion) == 3  # rest, forward and reverse all visited
