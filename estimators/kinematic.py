"""Kinematic baseline: integrate ``dvy/dt = ay - r vx`` open loop.

It uses no vehicle model and no feedback, so any sensor offset integrates into a drift that
grows linearly with time: the motivation for every other estimator here. Like every estimator
it rejects implausible samples and does not integrate at rest or reversing
(:mod:`estimators.robust`, with limits that hold for any road car).

Its step is one symbolic CasADi function (:mod:`estimators.scan`): ``step`` evaluates it on one
sample, ``run`` loops it over the record in generated C.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from estimators.base import Tags
from estimators.codegen import Layout, ScanFunction, compiled_scan
from estimators.robust import (
    GUARD_CARRY,
    GUARD_CHANNELS,
    GUARD_FLAGS,
    GUARD_START,
    MOTION_CODE,
    REST_VY_TIME_CONSTANT_S,
    GuardLimits,
    Motion,
    gate_symbolic,
    guard_flagged,
    guard_symbolic,
    record_guard_events,
)
from estimators.scan import ScanEstimator, row_layout
from estimators.validation import Interval

#: The readings, in :attr:`KinematicIntegrator.required_channels` order.
CHANNELS = ("ay", "yaw_rate", "vx")
ROW = row_layout(len(CHANNELS))
CARRY = Layout({"vy": 1, "held": 3, **GUARD_CARRY})
OUT = Layout({"y": 1, "flagged": 1, **GUARD_FLAGS})
_LIMITS = GuardLimits.generic()


def full_step() -> ca.Function:
    """The symbolic step ``(carry, row, consts) -> (carry_next, row_out)``.

    Between samples the readings are held (zero-order hold, forward Euler): the interval
    before a sample integrates the readings of the samples before it.
    """
    carry_sym, row_sym = CARRY.symbol("carry"), ROW.symbol("row")
    c, r = CARRY.split(carry_sym), ROW.split(row_sym)
    dt = r["dt"]
    ay_h, r_h, vx_h = (c["held"][i] for i in range(3))
    forward = c["motion"] == MOTION_CODE[Motion.FORWARD]
    vy = ca.if_else(forward, c["vy"] + dt * (ay_h - r_h * vx_h),
                    c["vy"] * ca.exp(-dt / REST_VY_TIME_CONSTANT_S))
    value = {ch: r["value"][i] for i, ch in enumerate(CHANNELS)}
    ok = {ch: r["ok"][i] for i, ch in enumerate(CHANNELS)}
    value["steering_wheel_angle"] = ok["steering_wheel_angle"] = 0.0  # not read
    passed, guard_next, flags = guard_symbolic(_LIMITS, c, r["t"], value, ok)
    held = ca.vertcat(*[ca.if_else(passed[ch], value[ch], c["held"][i])
                        for i, ch in enumerate(CHANNELS)])
    nxt = {**c, **guard_next, "vy": vy, "held": held,
           "motion": gate_symbolic(c["motion"], value["vx"], passed["vx"])}
    return ca.Function("kinematic_full", [carry_sym, row_sym, ca.SX.sym("c", 1)],
                       [CARRY.join(nxt), OUT.join({"y": vy, "flagged": guard_flagged(flags),
                                                   **flags})],
                       ["carry", "row", "consts"], ["carry_next", "row_out"])


_SCAN: dict[str, ScanFunction] = {}


def _scan() -> ScanFunction:
    if "kinematic" not in _SCAN:
        _SCAN["kinematic"] = compiled_scan(full_step())
    return _SCAN["kinematic"]


class KinematicIntegrator(ScanEstimator):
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

    required_channels = CHANNELS
    outputs = ("vy",)
    tags = Tags()
    row_layout = ROW
    out_layout = OUT
    _parameter_constraints = {
        "vy_initial": Interval(None, None, closed="neither"),  # any finite speed [m/s]
    }

    def __init__(self, vy_initial: float = 0.0) -> None:
        self.vy_initial = vy_initial

    def carry_layout(self) -> Layout:
        return CARRY

    def _scan(self) -> ScanFunction:
        return _scan()

    def _start(self) -> tuple[np.ndarray, np.ndarray]:
        return CARRY.values({"vy": self.vy_initial, "held": (0.0, 0.0, 0.0), **GUARD_START}), \
            np.zeros(1)

    def _record(self, t: float, z: np.ndarray, out: np.ndarray) -> None:
        raw = {ch: float(z[CHANNELS.index(ch)]) if ch in CHANNELS else float("nan")
               for ch in GUARD_CHANNELS}
        record_guard_events(_LIMITS, self.events_, self.rejected_, t, raw, out, OUT)

    @property
    def vy_(self) -> float:
        """Current lateral-velocity estimate [m/s]."""
        return float(self.carry_[CARRY.index("vy")])
