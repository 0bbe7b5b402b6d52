"""The compiled batch ``run`` of the Gaussian filters (:mod:`estimators.gaussian`).

The whole step of :meth:`estimators.gaussian.GaussianFilter._step` -- sample guard, motion gate
with hysteresis, first-sample initialisation, rest step with its offset learning and gate,
propagation and gated adaptive update, divergence guard, NIS and likelihood sums, event flags --
is one symbolic CasADi function of ``(carry, row, consts)``, looped over a whole record in
generated C (:func:`estimators.codegen.compiled_scan`): a record costs one call from Python.

Rows are the samples, each preceded by ``n_sub - 1`` prediction-only rows where the time step is
longer than :data:`estimators.gaussian.MAX_STEP_S` (``final`` = 0 on those), exactly the
sub-steps the per-step path makes. Non-finite readings arrive as value 0 with flag 0, so no NaN
enters the graph. Messages are not numbers: the graph returns per-sample flags (and the values
the messages quote), and :func:`replay` turns them into the same ``rejected_`` counts and
``events_`` the per-step path records, in the same order.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from estimators.codegen import Layout, ScanFunction, compiled_scan
from estimators.model import N_U, N_X, N_Y, Input, Output, State
from estimators.robust import (
    FINITE_MAX,
    GUARD_CARRY,
    GUARD_CHANNELS,
    GUARD_FLAGS,
    MOTION_CODE,
    REST_VY_TIME_CONSTANT_S,
    Motion,
    SampleGuard,
    all_of,
    gate_symbolic,
    guard_carry_of,
    guard_symbolic,
    replay_guard_events,
    restore_guard,
)

if TYPE_CHECKING:
    from estimators.gaussian import GaussianFilter

#: The readings of a row, in :attr:`GaussianFilter.required_channels` order.
CHANNELS = ("steering_wheel_angle", "ax", "yaw_rate", "ay", "vx")
ROW = Layout({"t": 1, "dt": 1, "dt_sub": 1, "final": 1, "value": 5, "ok": 5})
OUT = Layout({"y": 4, **GUARD_FLAGS, "gate_rejected": N_Y, "gate_first": N_Y,
              "reinit": 1, "reinit_vy": 1, "minors": N_X, "nis": 1, "nis_dof": 1})


def carry_layout(n_u: int) -> Layout:
    """Fields carried from sample to sample (``n_u`` inputs of the filter's step)."""
    return Layout({"x": N_X, "P": N_X * N_X, "u": n_u, "r_var": N_Y, "rest_r_var": N_Y,
                   "n_adapted": N_Y, "n_rest": N_Y, **GUARD_CARRY, "started": 1,
                   "resting": 1, "gated_run": N_Y, "nll": 1, "nis_sum": 1, "nis_dof_sum": 1,
                   "nis": 1, "nis_dof": 1, "innovation": N_Y, "in_sub": 1, "sched_speed": 1})


CONSTS = Layout({"q": N_X, "r_lo": N_Y, "r_hi": N_Y, "gate2": 1, "p0": N_X * N_X,
                 "ratio": 1, "tau": 1, "max_abs_vy": 1, "adaptive": 1})


def _not(c):
    return ca.logic_not(c)


def full_step(step: ca.Function, guard: SampleGuard, n_u: int, schedules_on_vx: bool,
              name: str) -> ca.Function:
    """The symbolic full step ``(carry, row, consts) -> (carry_next, row_out)``.

    ``step`` is the filter's propagation and gated adaptive update
    (:meth:`GaussianFilter.step_function`); ``guard`` gives the plausibility limits.
    """
    lay = carry_layout(n_u)
    carry_sym, row_sym, const_sym = lay.symbol("carry"), ROW.symbol("row"), CONSTS.symbol("c")
    c, r, k = lay.split(carry_sym), ROW.split(row_sym), CONSTS.split(const_sym)
    t, dt, dt_sub, final = r["t"], r["dt"], r["dt_sub"], r["final"]
    value = {ch: r["value"][i] for i, ch in enumerate(CHANNELS)}
    ok = {ch: r["ok"][i] for i, ch in enumerate(CHANNELS)}
    passed, guard_next, gflags = guard_symbolic(guard, c, t, value, ok)
    swa_ok, vx_ok = passed["steering_wheel_angle"], passed["vx"]
    yaw_ok, ay_ok = passed["yaw_rate"], passed["ay"]
    vx, yaw, ay = value["vx"], value["yaw_rate"], value["ay"]
    x, p = c["x"], ca.reshape(c["P"], N_X, N_X)
    # Inputs: a missing one is held at its last value.
    u_new = ca.SX(c["u"])
    u_new[Input.ROAD_WHEEL_ANGLE] = ca.if_else(swa_ok, value["steering_wheel_angle"] / k["ratio"],
                                               c["u"][Input.ROAD_WHEEL_ANGLE])
    u_new[Input.AX] = ca.if_else(ok["ax"], value["ax"], c["u"][Input.AX])
    if schedules_on_vx:
        # The filtered vx before this sample (before sub-steps changed it).
        u_new[N_U] = ca.if_else(c["in_sub"], c["sched_speed"], x[State.VX])
    motion = gate_symbolic(c["motion"], vx, vx_ok)
    forward = motion == MOTION_CODE[Motion.FORWARD]
    at_rest = motion == MOTION_CODE[Motion.REST]
    meas = [yaw, ay, vx]
    meas_ok = [yaw_ok, ay_ok, vx_ok]
    p0 = ca.reshape(k["p0"], N_X, N_X)

    def initialise(x_from, started):
        xi = ca.SX(x_from)
        xi[State.VX] = ca.if_else(vx_ok, vx, 0.0)
        xi[State.VY] = 0.0
        xi[State.YAW_RATE] = ca.if_else(yaw_ok, yaw - x_from[State.YAW_RATE_BIAS], 0.0)
        if not started:
            xi[State.YAW_RATE_BIAS] = 0.0
            xi[State.AY_BIAS] = 0.0
        return xi

    base = dict(c)
    base.update(guard_next)
    base["motion"] = motion
    base["u"] = u_new
    zeros_y = ca.SX.zeros(N_Y)

    # A: the first sample starts from what is measured.
    first = dict(base, x=initialise(x, False), P=ca.vec(p0), started=1.0)

    # B: at rest or reversing (offsets learnt at rest only).
    xb = ca.SX(x)
    xb[State.VY] = x[State.VY] * ca.exp(-dt / REST_VY_TIME_CONSTANT_S)
    xb[State.YAW_RATE] = 0.0
    xb[State.VX] = ca.if_else(vx_ok, vx, x[State.VX])
    pb = ca.SX.zeros(N_X, N_X)
    pb[State.YAW_RATE_BIAS:, State.YAW_RATE_BIAS:] = p[State.YAW_RATE_BIAS:,
                                                       State.YAW_RATE_BIAS:]
    pb[State.VX, State.VX] = c["r_var"][Output.VX]
    pb[State.VY, State.VY] = 0.02**2
    pb[State.YAW_RATE, State.YAW_RATE] = 0.005**2
    rest_r = ca.SX(c["rest_r_var"])
    n_rest = ca.SX(c["n_rest"])
    gated_b = ca.SX(c["gated_run"])
    rej_b, first_b = ca.SX.zeros(N_Y), ca.SX.zeros(N_Y)
    for b, o in ((State.YAW_RATE_BIAS, Output.YAW_RATE), (State.AY_BIAS, Output.AY)):
        pb[b, b] = pb[b, b] + k["q"][b] * dt
        have = ca.logic_and(meas_ok[o], at_rest)
        z = meas[o]
        nu = z - xb[b]
        s = pb[b, b] + rest_r[o]
        rej = ca.logic_and(have, nu * nu > k["gate2"] * s)
        acc = ca.logic_and(have, _not(rej))
        gain = pb[b, b] / s
        xb[b] = ca.if_else(acc, xb[b] + gain * nu, xb[b])
        pb[b, b] = ca.if_else(acc, pb[b, b] * (1.0 - gain), pb[b, b])
        contribution = ca.if_else(rej, k["gate2"] * s, (z - xb[b]) ** 2 + pb[b, b])
        rej_b[o], first_b[o] = rej, ca.logic_and(rej, _not(c["gated_run"][o]))
        gated_b[o] = ca.if_else(have, rej, c["gated_run"][o])
        adapt = ca.logic_and(have, k["adaptive"])
        n_rest[o] = n_rest[o] + adapt
        lam = ca.fmax(1.0 / n_rest[o], ca.fmin(dt / k["tau"], 1.0))
        matched = (1 - lam) * rest_r[o] + lam * contribution
        rest_r[o] = ca.if_else(adapt, ca.fmin(ca.fmax(matched, k["r_lo"][o]), k["r_hi"][o]),
                               rest_r[o])
    rest = dict(base, x=xb, P=ca.vec(pb), rest_r_var=rest_r, n_rest=n_rest, gated_run=gated_b,
                resting=1.0, nis=0.0, nis_dof=0.0)

    # C: moving (and the prediction-only sub-steps before a sample after a gap).
    x0 = ca.SX(x)
    x0[State.VX] = ca.if_else(ca.logic_and(c["resting"], vx_ok), vx, x[State.VX])
    mask = ca.vertcat(*[ca.logic_and(final, m) for m in meas_ok])
    # A reading the guard rejected may be huge: keep it out of the arithmetic altogether.
    z_in = ca.vertcat(*[ca.if_else(m, v, 0.0) for m, v in zip(meas_ok, meas, strict=True)])
    adapt_c = [ca.logic_and(mask[i], k["adaptive"]) for i in range(N_Y)]
    n_adapted = ca.vertcat(*[c["n_adapted"][i] + adapt_c[i] for i in range(N_Y)])
    lam_c = ca.vertcat(*[ca.if_else(adapt_c[i], ca.fmax(1.0 / n_adapted[i],
                                                        ca.fmin(dt / k["tau"], 1.0)), 0.0)
                         for i in range(N_Y)])
    x_new, p_new, nu, nis, minors, accepted, r_new, log_det = step(
        x0, ca.reshape(c["P"], N_X, N_X), c["u"], u_new, dt_sub, z_in, mask, k["q"], c["r_var"],
        k["gate2"] * ca.SX.ones(N_Y), lam_c, k["r_lo"], k["r_hi"])
    took = [ca.logic_and(mask[i], accepted[i] > 0) for i in range(N_Y)]
    rej_c = ca.vertcat(*[ca.logic_and(mask[i], _not(accepted[i] > 0)) for i in range(N_Y)])
    first_c = ca.vertcat(*[ca.logic_and(rej_c[i], _not(c["gated_run"][i])) for i in range(N_Y)])
    gated_c = ca.vertcat(*[ca.if_else(mask[i], rej_c[i], c["gated_run"][i])
                           for i in range(N_Y)])
    dof = took[0] + took[1] + took[2]
    outs = ca.vertcat(x_new, ca.vec(p_new), nu, nis, minors, accepted, r_new, log_det)
    finite = all_of(*[ca.fabs(outs[i]) <= FINITE_MAX for i in range(outs.numel())])
    healthy = all_of(*[minors[i] > 0 for i in range(N_X)],
                   ca.fabs(x_new[State.VY]) < k["max_abs_vy"], finite)
    some = dof > 0
    moving = dict(
        base, x=ca.if_else(healthy, x_new, initialise(x0, True)),
        P=ca.if_else(healthy, ca.vec(p_new), ca.vec(p0)),
        r_var=ca.if_else(ca.logic_and(healthy, k["adaptive"]), r_new, c["r_var"]),
        n_adapted=n_adapted, gated_run=gated_c,
        nll=c["nll"] + ca.if_else(some, 0.5 * (dof * math.log(2.0 * math.pi) + log_det + nis),
                                  0.0),
        nis_sum=c["nis_sum"] + ca.if_else(some, nis, 0.0), nis_dof_sum=c["nis_dof_sum"] + dof,
        nis=nis, nis_dof=dof, innovation=nu, resting=0.0, in_sub=0.0)
    sub = dict(c, x=x_new, P=ca.vec(p_new), innovation=nu, resting=0.0, in_sub=1.0,
               sched_speed=ca.if_else(c["in_sub"], c["sched_speed"], x[State.VX]))

    started = c["started"]
    done = ca.if_else(started, ca.if_else(forward, lay.join(moving), lay.join(rest)),
                      lay.join(first))
    sub_next = ca.if_else(all_of(started, forward), lay.join(sub), carry_sym)
    carry_next = ca.if_else(final, done, sub_next)
    new = lay.split(carry_next)
    p_next = ca.reshape(new["P"], N_X, N_X)
    y = ca.vertcat(new["x"][State.VY], new["x"][State.VX], new["x"][State.YAW_RATE],
                   p_next[State.VY, State.VY])
    in_motion = all_of(started, forward)
    in_rest = all_of(started, _not(forward))
    row_out = OUT.join({
        "y": y, **gflags,
        "gate_rejected": ca.if_else(in_motion, rej_c, ca.if_else(in_rest, rej_b, zeros_y)),
        "gate_first": ca.if_else(in_motion, first_c, ca.if_else(in_rest, first_b, zeros_y)),
        "reinit": ca.logic_and(in_motion, _not(healthy)), "reinit_vy": x_new[State.VY],
        "minors": minors, "nis": new["nis"], "nis_dof": new["nis_dof"]})
    return ca.Function(name, [carry_sym, row_sym, const_sym], [carry_next, row_out],
                       ["carry", "row", "consts"], ["carry_next", "row_out"])


def expand_rows(t: np.ndarray, z: np.ndarray, dt0: float, max_step_s: float) -> np.ndarray:
    """The rows of a record: each sample, preceded by its prediction-only sub-steps.

    ``t`` [s] and ``z`` (readings in :data:`CHANNELS` order, NaN where missing) as from
    :func:`estimators.base.validate_stream`; ``dt0`` is the first sample's time step (0 at a
    stream's start).
    """
    dt = np.empty(len(t))
    dt[0] = dt0
    dt[1:] = np.diff(t)
    # The per-step path's count: max(1, ceil(dt / MAX_STEP_S - 1e-9)).
    n_sub = np.maximum(1, np.ceil(dt / max_step_s - 1e-9)).astype(np.int64)
    rows = np.empty((len(t), ROW.size))
    rows[:, ROW.index("t")] = t
    rows[:, ROW.index("dt")] = dt
    rows[:, ROW.index("dt_sub")] = dt / n_sub
    rows[:, ROW.index("final")] = 1.0
    ok = np.isfinite(z)
    rows[:, ROW["value"]] = np.where(ok, z, 0.0)
    rows[:, ROW["ok"]] = ok
    if np.all(n_sub == 1):
        return rows
    rep = np.repeat(np.arange(len(t)), n_sub)
    expanded = rows[rep]
    # The last copy of each sample is the sample; the ones before it its sub-steps.
    last = np.cumsum(n_sub) - 1
    expanded[:, ROW.index("final")] = 0.0
    expanded[last, ROW.index("final")] = 1.0
    return expanded


class BatchRunner:
    """The compiled full step of one filter configuration (built once per graph)."""

    def __init__(self, est: GaussianFilter, step: ca.Function) -> None:
        n_u = step.size1_in(2)
        self.carry = carry_layout(n_u)
        self.n_u = n_u
        self.scan: ScanFunction = compiled_scan(full_step(
            step, est.guard_, n_u, est._schedules_on_vx, f"{est._kind}_full"))


def carry_of(est: GaussianFilter) -> np.ndarray:
    """The flat carry of a filter's current (per-step path) state."""
    lay_c = carry_layout(est.layout_["u"].stop - est.layout_["u"].start)
    w = est.fn_.inputs[0][:, 0]
    lay = est.layout_
    parts = {
        "x": w[lay["x"]], "P": w[lay["P"]], "u": w[lay["u"]], "r_var": w[lay["r_var"]],
        "rest_r_var": est.rest_r_var_, "n_adapted": est.n_adapted_, "n_rest": est.n_rest_,
        **guard_carry_of(est.guard_, est.gate_), "started": [float(est.started_)],
        "resting": [float(est.resting_)], "gated_run": [float(g) for g in est._gated_run],
        "nll": [est.nll_], "nis_sum": [est.nis_sum_], "nis_dof_sum": [est.nis_dof_sum_],
        "nis": [est.nis_], "nis_dof": [est.nis_dof_], "innovation": est.innovation_,
        "in_sub": [0.0], "sched_speed": [0.0]}
    carry = np.empty(lay_c.size)
    for name, s in lay_c.slices.items():
        carry[s] = np.asarray(parts[name], float)
    return carry


def consts_of(est: GaussianFilter) -> np.ndarray:
    """The constants of a filter's run (noise, bounds, gate, initial covariance, limits)."""
    w = est.fn_.inputs[0][:, 0]
    lay = est.layout_
    consts = np.empty(CONSTS.size)
    consts[CONSTS["q"]] = w[lay["q"]]
    consts[CONSTS["r_lo"]] = w[lay["r_lo"]]
    consts[CONSTS["r_hi"]] = w[lay["r_hi"]]
    consts[CONSTS.index("gate2")] = w[lay["gate2"].start]
    consts[CONSTS["p0"]] = est.p0_
    consts[CONSTS.index("ratio")] = est.ratio_
    consts[CONSTS.index("tau")] = est.adapt_tau_s_
    consts[CONSTS.index("max_abs_vy")] = est.max_abs_vy_m_s
    consts[CONSTS.index("adaptive")] = float(bool(est.adaptive))
    return consts


def restore(est: GaussianFilter, carry: np.ndarray, lay_c: Layout) -> None:
    """Load a carry into the filter's per-step state, so streaming can go on from it."""
    w = est.fn_.inputs[0][:, 0]
    lay = est.layout_
    for name in ("x", "P", "u", "r_var"):
        w[lay[name]] = carry[lay_c[name]]
    est.fn_.outputs[0][lay["out_innovation"], 0] = carry[lay_c["innovation"]]
    est.rest_r_var_ = carry[lay_c["rest_r_var"]].copy()
    est.n_adapted_ = [int(v) for v in carry[lay_c["n_adapted"]]]
    est.n_rest_ = [int(v) for v in carry[lay_c["n_rest"]]]
    restore_guard(est.guard_, est.gate_, carry, lay_c)
    est.started_ = bool(carry[lay_c.index("started")] > 0)
    est.resting_ = bool(carry[lay_c.index("resting")] > 0)
    est._gated_run = [bool(v > 0) for v in carry[lay_c["gated_run"]]]
    est.nll_ = float(carry[lay_c.index("nll")])
    est.nis_sum_ = float(carry[lay_c.index("nis_sum")])
    est.nis_dof_sum_ = int(carry[lay_c.index("nis_dof_sum")])
    est.nis_ = float(carry[lay_c.index("nis")])
    est.nis_dof_ = int(carry[lay_c.index("nis_dof")])


def replay(est: GaussianFilter, t: np.ndarray, z: np.ndarray, outs: np.ndarray) -> None:
    """Record the rejections and events of a batch (the samples' rows only) on ``est``."""
    flagged = np.flatnonzero(
        outs[:, OUT["guard_rejected"]].any(axis=1) | outs[:, OUT["gate_rejected"]].any(axis=1)
        | (outs[:, OUT.index("reinit")] > 0))
    column = {ch: CHANNELS.index(ch) for ch in GUARD_CHANNELS}
    meas_col = (CHANNELS.index("yaw_rate"), CHANNELS.index("ay"), CHANNELS.index("vx"))
    for i in flagged.tolist():
        row, tk = outs[i], float(t[i])
        raw = {ch: float(z[i, column[ch]]) for ch in GUARD_CHANNELS}
        replay_guard_events(est.guard_, tk, raw, row, OUT)
        rej, first = row[OUT["gate_rejected"]], row[OUT["gate_first"]]
        for ch in range(N_Y):
            if rej[ch] > 0:
                est._record_gate_rejection(tk, ch, float(z[i, meas_col[ch]]), bool(first[ch] > 0))
        if row[OUT.index("reinit")] > 0:
            vy = float(row[OUT.index("reinit_vy")])
            minors = [float(v) for v in row[OUT["minors"]]]
            est.events_.append((tk, f"re-initialised: vy={vy!r}, minors={minors!r}"))


def run_compiled(est: GaussianFilter, runner: BatchRunner, t: np.ndarray, z: np.ndarray,
                 max_step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Advance ``est`` over samples ``t``, ``z`` with ``runner``'s compiled loop.

    Returns the outputs (one row per sample) and the (nis, nis_dof) after each sample; leaves
    ``est`` in the state the ``step`` loop would (events and counts included).
    """
    if est.t_prev_ is not None and not t[0] > est.t_prev_:
        raise ValueError(f"time stamps must be finite and strictly increasing: got "
                         f"t={float(t[0])!r} after t={est.t_prev_!r}")
    dt0 = 0.0 if est.t_prev_ is None else float(t[0]) - est.t_prev_
    rows = expand_rows(t, z, dt0, max_step_s)
    carry, outs = runner.scan(carry_of(est), rows, consts_of(est))
    if len(rows) != len(t):
        outs = outs[rows[:, ROW.index("final")] > 0]
    replay(est, t, z, outs)
    restore(est, carry, runner.carry)
    est.t_prev_ = float(t[-1])
    nis = np.column_stack([outs[:, OUT.index("nis")], outs[:, OUT.index("nis_dof")]])
    return outs[:, OUT["y"]], nis
