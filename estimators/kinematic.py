"""Kinematic baseline: integrate ``dvy/dt = ay - r vx`` open loop.

It uses no vehicle model and no feedback, so any sensor offset integrates into a drift that
grows linearly with time: the motivation for every other estimator here. Like every estimator
it rejects implausible samples and does not integrate at rest or reversing
(:mod:`estimators.robust`, with limits that hold for any road car).

``run`` is the same step as one symbolic CasADi function looped over the record in generated C
(:func:`estimators.codegen.compiled_scan`); the tests check it equals the ``step`` loop.
"""

from __future__ import annotations

import math
import os
from typing import ClassVar

import casadi as ca
import numpy as np
import pandas as pd

from estimators.base import Estimator, Tags, compiled_run_applies, validate_stream
from estimators.codegen import Layout, ScanFunction, compiled_scan
from estimators.robust import (
    GUARD_CARRY,
    GUARD_CHANNELS,
    GUARD_FLAGS,
    MOTION_CODE,
    REST_VY_TIME_CONSTANT_S,
    Motion,
    MotionGate,
    SampleGuard,
    gate_symbolic,
    guard_carry_of,
    guard_symbolic,
    replay_guard_events,
    rest_decay,
    restore_guard,
)
from estimators.validation import Interval

#: Flat layouts of the compiled step: the readings (ay, yaw_rate, vx) and what is carried.
_ROW = Layout({"t": 1, "dt": 1, "value": 3, "ok": 3})
_CARRY = Layout({"vy": 1, "held": 3, **GUARD_CARRY})
_OUT = Layout({"vy": 1, **GUARD_FLAGS})
_SCAN: dict[str, ScanFunction] = {}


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
    #: The Python methods the compiled ``run`` mirrors (see :func:`compiled_run_applies`).
    compiled_step_logic: ClassVar[tuple[str, ...]] = ("_step", "_reset")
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

    def run(self, stream: pd.DataFrame) -> pd.DataFrame:
        """Reset, then integrate over a whole stream in one compiled loop; equal to the
        :meth:`step` loop (see :meth:`estimators.base.Estimator.run`); a subclass that
        redefines the step takes the step loop."""
        if not compiled_run_applies(self):
            return Estimator.run(self, stream)
        self.validate_params()
        t, z = validate_stream(stream, self.required_channels)
        self.reset()
        rows = np.empty((len(t), _ROW.size))
        rows[:, _ROW.index("t")] = t
        rows[:, _ROW.index("dt")] = np.diff(t, prepend=t[0])
        ok = np.isfinite(z)
        rows[:, _ROW["value"]] = np.where(ok, z, 0.0)
        rows[:, _ROW["ok"]] = ok
        carry0 = np.empty(_CARRY.size)
        parts = {"vy": [self.vy_], "held": self.held_, **guard_carry_of(self.guard_, self.gate_)}
        for name, sl in _CARRY.slices.items():
            carry0[sl] = parts[name]
        carry, outs = _scan()(carry0, rows, np.zeros(1))
        flagged = np.flatnonzero(outs[:, _OUT["guard_rejected"]].any(axis=1))
        column = {"ay": 0, "yaw_rate": 1, "vx": 2}
        for i in flagged.tolist():
            raw = {ch: float(z[i, column[ch]]) if ch in column else math.nan
                   for ch in GUARD_CHANNELS}
            replay_guard_events(self.guard_, float(t[i]), raw, outs[i], _OUT)
        self.vy_ = float(carry[_CARRY.index("vy")])
        self.held_ = [float(v) for v in carry[_CARRY["held"]]]
        restore_guard(self.guard_, self.gate_, carry, _CARRY)
        self.t_prev_ = float(t[-1])
        frame = pd.DataFrame({"vy": outs[:, _OUT.index("vy")]})
        frame.insert(0, "t", t)
        return frame


def _scan() -> ScanFunction:
    """The compiled loop of :meth:`KinematicIntegrator._step` (built once per process)."""
    key = "LVT_NO_CODEGEN=" + str(os.environ.get("LVT_NO_CODEGEN"))
    if key not in _SCAN:
        carry_sym, row_sym = _CARRY.symbol("carry"), _ROW.symbol("row")
        c, r = _CARRY.split(carry_sym), _ROW.split(row_sym)
        dt = r["dt"]
        ay_h, r_h, vx_h = (c["held"][i] for i in range(3))
        forward = c["motion"] == MOTION_CODE[Motion.FORWARD]
        vy = ca.if_else(forward, c["vy"] + dt * (ay_h - r_h * vx_h),
                        c["vy"] * ca.exp(-dt / REST_VY_TIME_CONSTANT_S))
        value = {"ay": r["value"][0], "yaw_rate": r["value"][1], "vx": r["value"][2],
                 "steering_wheel_angle": 0.0}
        ok = {"ay": r["ok"][0], "yaw_rate": r["ok"][1], "vx": r["ok"][2],
              "steering_wheel_angle": 0.0}  # not read: the guard skips it
        passed, guard_next, flags = guard_symbolic(SampleGuard.generic(), c, r["t"], value, ok)
        held = ca.vertcat(*[ca.if_else(passed[ch], value[ch], c["held"][i])
                            for i, ch in enumerate(("ay", "yaw_rate", "vx"))])
        nxt = {**c, **guard_next, "vy": vy, "held": held,
               "motion": gate_symbolic(c["motion"], value["vx"], passed["vx"])}
        fn = ca.Function("kinematic_full", [carry_sym, row_sym, ca.SX.sym("c", 1)],
                         [_CARRY.join(nxt), _OUT.join({"vy": vy, **flags})],
                         ["carry", "row", "consts"], ["carry_next", "row_out"])
        _SCAN[key] = compiled_scan(fn)
    return _SCAN[key]
