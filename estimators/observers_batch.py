"""The compiled batch ``run`` of the scheduled observers (:mod:`estimators.observers`).

The step of :meth:`estimators.observers.ScheduledObserver._step` -- sample guard, start on the
first yaw-rate reading, Euler sub-steps of the observer while driving forward, divergence
restart, rest/reverse branch with offset learning, held inputs, motion gate -- is one symbolic
CasADi function of ``(carry, row, consts)`` looped over the record in generated C
(:func:`estimators.codegen.compiled_scan`).

The gain schedule is a table lookup on the held speed, which is known before the loop (the last
reading of ``vx`` that passed the guard): the interpolated matrices are computed for all samples
at once by the same :meth:`ScheduledObserver.matrices_at` formula and enter each row. A sample
whose interval needs ``n_sub`` Euler sub-steps becomes ``n_sub`` rows, the last one
(``final`` = 1) doing everything after the integration, as the per-step loop does.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from estimators.codegen import Layout, ScanFunction, compiled_scan
from estimators.robust import (
    FINITE_MAX,
    GUARD_CARRY,
    GUARD_CHANNELS,
    GUARD_FLAGS,
    MAX_SPEED_M_S,
    MOTION_CODE,
    REST_VY_TIME_CONSTANT_S,
    Motion,
    all_of,
    gate_symbolic,
    guard_carry_of,
    guard_symbolic,
    replay_guard_events,
    restore_guard,
)

if TYPE_CHECKING:
    from estimators.observers import ScheduledObserver

#: The readings of a row, in :attr:`ScheduledObserver.required_channels` order.
CHANNELS = ("steering_wheel_angle", "yaw_rate", "ay", "vx")
N_S, N_M = 4, 2
VY, R, R_BIAS, AY_BIAS = range(N_S)
ROW = Layout({"t": 1, "dt": 1, "h": 1, "final": 1, "value": 4, "ok": 4, "A": N_S * N_S,
              "B": N_S, "C": N_M * N_S, "D": N_M, "L": N_S * N_M})
CARRY = Layout({"x": N_S, "started": 1, "held_delta": 1, "held_speed": 1, **GUARD_CARRY})
CONSTS = Layout({"ratio": 1, "bias_pole": 1, "rho": N_M, "phi": N_M, "sliding": 1,
                 "max_angle": 1, "max_rate": 1, "ay_limit": 1})
OUT = Layout({"y": 2, **GUARD_FLAGS, "restart": 1, "diverged": N_S})


def full_step(max_abs_vy_m_s: float, name: str) -> ca.Function:
    """The symbolic full step ``(carry, row, consts) -> (carry_next, row_out)``.

    Everything vehicle-specific (schedule, guard limits, steering ratio) is an input, so one
    compiled library serves every vehicle.
    """
    carry_sym, row_sym, const_sym = CARRY.symbol("carry"), ROW.symbol("row"), CONSTS.symbol("c")
    c, r, k = CARRY.split(carry_sym), ROW.split(row_sym), CONSTS.split(const_sym)
    t, dt, h, final = r["t"], r["dt"], r["h"], r["final"]
    value = {ch: r["value"][i] for i, ch in enumerate(CHANNELS)}
    ok = {ch: r["ok"][i] for i, ch in enumerate(CHANNELS)}
    limits = SimpleNamespace(max_angle=k["max_angle"], max_rate=k["max_rate"],
                             ay_limit=k["ay_limit"])
    passed, guard_next, gflags = guard_symbolic(limits, c, t, value, ok)
    r_ok, ay_ok = passed["yaw_rate"], passed["ay"]
    r_meas, ay_meas = value["yaw_rate"], value["ay"]
    # numpy's matrices are row-major: reshape the row-major flat entries.
    a = ca.reshape(r["A"], N_S, N_S).T
    b = r["B"]
    cm = ca.reshape(r["C"], N_S, N_M).T
    d = r["D"]
    gain = ca.reshape(r["L"], N_M, N_S).T
    x = c["x"]
    delta = c["held_delta"]
    integrate = ca.logic_and(ca.logic_and(c["started"], dt > 0),
                             c["motion"] == MOTION_CODE[Motion.FORWARD])
    have = [r_ok, ay_ok]
    y = [ca.if_else(r_ok, r_meas, 0.0), ca.if_else(ay_ok, ay_meas, 0.0)]
    pred = cm @ x
    e = ca.vertcat(*[ca.if_else(have[i], y[i] - pred[i] - d[i] * delta, 0.0)
                     for i in range(N_M)])
    switching = e + k["rho"] * ca.tanh(e / k["phi"])
    corr = ca.if_else(k["sliding"], switching, e)
    x_euler = x + h * (a @ x + b * delta + gain @ corr)
    x_int = ca.if_else(integrate, x_euler, x)
    # After the last sub-step: the divergence restart.
    finite = all_of(*[ca.fabs(x_int[i]) <= FINITE_MAX for i in range(x_int.numel())])
    healthy = ca.logic_and(finite, ca.fabs(x_int[VY]) < max_abs_vy_m_s)
    restart = ca.logic_and(integrate, ca.logic_not(healthy))
    x_restart = ca.vertcat(0.0, ca.if_else(r_ok, r_meas, 0.0), 0.0, 0.0)
    x_moved = ca.if_else(restart, x_restart, x_int)
    # Rest or reverse (dt > 0, started, not forward): nothing integrated, offsets at rest.
    resting = ca.logic_and(ca.logic_and(c["started"], dt > 0), ca.logic_not(integrate))
    at_rest = c["motion"] == MOTION_CODE[Motion.REST]
    gain_rest = ca.if_else(at_rest, 1.0 - ca.exp(-dt * k["bias_pole"]), 0.0)
    xr = ca.SX(x)
    xr[VY] = x[VY] * ca.exp(-dt / REST_VY_TIME_CONSTANT_S)
    xr[R] = 0.0
    xr[R_BIAS] = ca.if_else(r_ok, x[R_BIAS] + gain_rest * (r_meas - x[R_BIAS]), x[R_BIAS])
    xr[AY_BIAS] = ca.if_else(ay_ok, x[AY_BIAS] + gain_rest * (ay_meas - x[AY_BIAS]),
                             x[AY_BIAS])
    # Not started: the first yaw-rate reading starts the state.
    xs = ca.SX(x)
    xs[R] = ca.if_else(r_ok, r_meas, x[R])
    x_final = ca.if_else(c["started"], ca.if_else(resting, xr, x_moved), xs)
    started = ca.logic_or(c["started"], r_ok)
    vx_ok = passed["vx"]
    done = {**c, **guard_next}
    done.update(x=x_final, started=started,
                held_delta=ca.if_else(passed["steering_wheel_angle"],
                                      value["steering_wheel_angle"] / k["ratio"], delta),
                held_speed=ca.if_else(vx_ok, value["vx"], c["held_speed"]),
                motion=gate_symbolic(c["motion"], value["vx"], vx_ok))
    sub = dict(c, x=x_int)
    carry_next = ca.if_else(final, CARRY.join(done), CARRY.join(sub))
    row_out = OUT.join({"y": ca.vertcat(x_final[VY], x_final[R]), **gflags,
                        "restart": restart, "diverged": x_int})
    return ca.Function(name, [carry_sym, row_sym, const_sym], [carry_next, row_out],
                       ["carry", "row", "consts"], ["carry_next", "row_out"])


_RUNNERS: dict[tuple, ScanFunction] = {}


def runner(max_abs_vy_m_s: float) -> ScanFunction:
    """The compiled loop (one per divergence bound, for every vehicle)."""
    key = float(max_abs_vy_m_s)
    if key not in _RUNNERS:
        _RUNNERS[key] = compiled_scan(full_step(max_abs_vy_m_s, "observer_full"))
    return _RUNNERS[key]


def held_speeds(vx: np.ndarray, held0: float) -> np.ndarray:
    """The held speed [m/s] before each sample: the last guarded ``vx`` reading before it."""
    good = np.isfinite(vx) & ~(np.abs(np.nan_to_num(vx)) > MAX_SPEED_M_S)
    idx = np.where(good, np.arange(len(vx)), -1)
    last = np.maximum.accumulate(idx)
    before = np.empty(len(vx), dtype=np.int64)
    before[0] = -1
    before[1:] = last[:-1]
    return np.where(before >= 0, vx[np.maximum(before, 0)], held0)


def rows_of(est: ScheduledObserver, t: np.ndarray, z: np.ndarray, dt0: float,
            euler_margin: float) -> np.ndarray:
    """The rows of a record: each sample as ``n_sub`` rows with its scheduled matrices."""
    n = len(t)
    dt = np.empty(n)
    dt[0] = dt0
    dt[1:] = np.diff(t)
    speed = held_speeds(z[:, CHANNELS.index("vx")], est.held_[1])
    a, b, c, d, gain, pmax = est.matrices_along(speed)
    n_sub = np.maximum(1, np.ceil(dt * pmax / euler_margin)).astype(np.int64)
    rows = np.empty((n, ROW.size))
    rows[:, ROW.index("t")] = t
    rows[:, ROW.index("dt")] = dt
    rows[:, ROW.index("h")] = dt / n_sub
    rows[:, ROW.index("final")] = 1.0
    ok = np.isfinite(z)
    rows[:, ROW["value"]] = np.where(ok, z, 0.0)
    rows[:, ROW["ok"]] = ok
    for name, m in (("A", a), ("B", b), ("C", c), ("D", d), ("L", gain)):
        rows[:, ROW[name]] = m.reshape(n, -1)
    if np.all(n_sub == 1):
        return rows
    expanded = rows[np.repeat(np.arange(n), n_sub)]
    expanded[:, ROW.index("final")] = 0.0
    expanded[np.cumsum(n_sub) - 1, ROW.index("final")] = 1.0
    return expanded


def carry_of(est: ScheduledObserver) -> np.ndarray:
    """The flat carry of an observer's current (per-step path) state."""
    parts = {"x": est.x_, "started": [float(est.started_)], "held_delta": [est.held_[0]],
             "held_speed": [est.held_[1]], **guard_carry_of(est.guard_, est.gate_)}
    carry = np.empty(CARRY.size)
    for name, s in CARRY.slices.items():
        carry[s] = np.asarray(parts[name], float)
    return carry


def consts_of(est: ScheduledObserver) -> np.ndarray:
    """The constants of an observer's run."""
    consts = np.zeros(CONSTS.size)
    consts[CONSTS.index("ratio")] = est.ratio_
    consts[CONSTS.index("bias_pole")] = est.bias_pole_1_s
    guard = est.guard_
    consts[CONSTS.index("max_angle")] = guard.max_angle
    consts[CONSTS.index("max_rate")] = guard.max_rate
    consts[CONSTS.index("ay_limit")] = guard.ay_limit
    terms = est.switching_terms()
    consts[CONSTS["phi"]] = 1.0  # unused without a switching term, but never a 0 divisor
    if terms is not None:
        consts[CONSTS["rho"]], consts[CONSTS["phi"]] = terms
        consts[CONSTS.index("sliding")] = 1.0
    return consts


def restore(est: ScheduledObserver, carry: np.ndarray) -> None:
    """Load a carry into the observer's per-step state."""
    est.x_ = carry[CARRY["x"]].copy()
    est.started_ = bool(carry[CARRY.index("started")] > 0)
    est.held_ = [float(carry[CARRY.index("held_delta")]), float(carry[CARRY.index("held_speed")])]
    restore_guard(est.guard_, est.gate_, carry, CARRY)


def replay(est: ScheduledObserver, t: np.ndarray, z: np.ndarray, outs: np.ndarray) -> None:
    """Record the rejections and restarts of a batch (the samples' rows) on ``est``."""
    flagged = np.flatnonzero(outs[:, OUT["guard_rejected"]].any(axis=1)
                             | (outs[:, OUT.index("restart")] > 0))
    column = {ch: CHANNELS.index(ch) for ch in GUARD_CHANNELS}
    for i in flagged.tolist():
        row, tk = outs[i], float(t[i])
        replay_guard_events(est.guard_, tk, {ch: float(z[i, column[ch]])
                                             for ch in GUARD_CHANNELS}, row, OUT)
        if row[OUT.index("restart")] > 0:
            state = [float(v) for v in row[OUT["diverged"]]]
            est.events_.append((tk, f"restarted: state {state!r}"))


def run_compiled(est: ScheduledObserver, t: np.ndarray, z: np.ndarray,
                 euler_margin: float, max_abs_vy_m_s: float) -> np.ndarray:
    """Advance ``est`` over samples ``t``, ``z``; returns the outputs, one row per sample."""
    if est.t_prev_ is not None and not t[0] > est.t_prev_:
        raise ValueError(f"time stamps must be finite and strictly increasing: got "
                         f"t={float(t[0])!r} after t={est.t_prev_!r}")
    dt0 = 0.0 if est.t_prev_ is None else float(t[0]) - est.t_prev_
    rows = rows_of(est, t, z, dt0, euler_margin)
    carry, outs = runner(max_abs_vy_m_s)(carry_of(est), rows, consts_of(est))
    if len(rows) != len(t):
        outs = outs[rows[:, ROW.index("final")] > 0]
    replay(est, t, z, outs)
    restore(est, carry)
    est.t_prev_ = float(t[-1])
    return outs[:, OUT["y"]]

