"""Kinematic baseline: integrate ``dvy/dt = ay - r vx`` open loop.

It uses no vehicle model and no feedback, so any sensor offset integrates into a drift that
grows linearly with time: the motivation for every other estimator here. Like every estimator
it rejects implausible samples and does not integrate at rest or reversing
(:mod:`estimators.robust`, with limits that hold for any road car).
"""

from __future__ import annotations

import math

from estimators.base import Estimator, Tags
from estimators.robust import Motion, MotionGate, SampleGuard, rest_decay
from estimators.validation import Interval


class KinematicIntegrator(Estimator):
    """Open-loop integration of the body-frame kinematics.

    Parameters
    ----------
    vy_initial : float
        Lateral velocity at the first sample [m/s].

    Notes
    -----
    Between samples the readings are held (zero-order hold, forward Euler), so the estimate at
    ``t_k`` uses only samples before ``t_k``. A channel without a measurement keeps its last
    valid reading (0 before the first), the way a CAN receiver holds a signal.
    """

    required_channels = ("ay", "yaw_rate", "vx")
    outputs = ("vy",)
    tags = Tags()
    _parameter_constraints = {
        "vy_initial": Interval(None, None, closed="neither"),  # any finite speed [m/s]
    }

    def __init__(self, vy_initial: float = 0.0) -> None:
        self.vy_initial = vy_initial

    def _reset(self) -> None:
        self.vy_ = float(self.vy_initial)
        self.held_ = [0.0, 0.0, 0.0]  # ay [m/s^2], yaw rate [rad/s], vx [m/s]
        self.guard_ = SampleGuard.generic()
        self.gate_ = MotionGate()
        self.events_ = self.guard_.events

    def _step(self, t: float, dt: float, z: tuple[float, ...]) -> tuple[float, ...]:
        ay, r, vx = self.held_
        if self.gate_.motion is Motion.FORWARD:
            self.vy_ += dt * (ay - r * vx)
        else:  # rest or reverse: nothing is integrated
            self.vy_ *= rest_decay(dt)
        guard = self.guard_
        vx_new = guard.vx(t, z[2])
        clean = (guard.ay(t, z[0]), guard.yaw_rate(t, z[1], vx_new), vx_new)
        held = self.held_
        for i, v in enumerate(clean):
            if not math.isnan(v):
                held[i] = v
        self.gate_.update(vx_new)
        return (self.vy_,)
