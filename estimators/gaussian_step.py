"""The whole step of the Gaussian filters (:mod:`estimators.gaussian`), as one symbolic function.

Sample guard, motion gate with hysteresis, first-sample initialisation, rest step with its
offset learning and gate, propagation and gated adaptive update, divergence guard, NIS and
likelihood sums, event flags: one CasADi function of ``(carry, row, consts)``
(:mod:`estimators.scan`), the only definition of what a filter does with a sample. ``step``
evaluates it on one sample's rows, ``run`` loops it over the record in generated C.

Rows are the samples, each preceded by ``n_sub - 1`` prediction-only rows where the time step is
longer than :data:`MAX_STEP_S` (``final`` = 0 on those). Non-finite readings arrive as value 0
with flag 0, so no NaN enters the graph. Messages are not numbers: the graph returns per-sample
flags (and the values the messages quote), from which the filter records its ``rejected_``
counts and ``events_``.
"""

from __future__ import annotations

import math

import casadi as ca

from estimators.codegen import Layout
from estimators.model import N_U, N_X, N_Y, Input, Output, State
from estimators.robust import (
    FINITE_MAX,
    GUARD_CARRY,
    GUARD_FLAGS,
    MOTION_CODE,
    REST_VY_TIME_CONSTANT_S,
    GuardLimits,
    Motion,
    all_of,
    gate_symbolic,
    guard_flagged,
    guard_symbolic,
)
from estimators.scan import row_layout

#: Longest interval [s] integrated in one Runge-Kutta step; longer gaps are split.
MAX_STEP_S = 0.02
#: Std of vy [m/s] and of the yaw rate [rad/s] at rest (the car is not moving sideways).
REST_STD = {State.VY: 0.02, State.YAW_RATE: 0.005}
#: The readings of a row, in :attr:`GaussianFilter.required_channels` order.
CHANNELS = ("steering_wheel_angle", "ax", "yaw_rate", "ay", "vx")
ROW = row_layout(len(CHANNELS))
OUT = Layout({"y": 4, "flagged": 1, **GUARD_FLAGS, "gate_rejected": N_Y, "gate_first": N_Y,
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


def full_step(step: ca.Function, guard: GuardLimits, n_u: int, schedules_on_vx: bool,
              name: str) -> ca.Function:
    """The symbolic full step ``(carry, row, consts) -> (carry_next, row_out)``.

    ``step`` is the filter's propagation and gated adaptive update
    (:meth:`GaussianFilter.step_function`); ``guard`` gives the plausibility limits.
    """
    lay = carry_layout(n_u)
    carry_sym, row_sym, const_sym = lay.symbol("carry"), ROW.symbol("row"), CONSTS.symbol("c")
    c, r, k = lay.split(carry_sym), ROW.split(row_sym), CONSTS.split(const_sym)
    t, dt, dt_sub, final = r["t"], r["dt"], r["h"], r["final"]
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
    for s, std in REST_STD.items():
        pb[s, s] = std**2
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
    rejected = ca.if_else(in_motion, rej_c, ca.if_else(in_rest, rej_b, zeros_y))
    reinit = ca.logic_and(in_motion, _not(healthy))
    row_out = OUT.join({
        "y": y, "flagged": ca.logic_or(ca.logic_or(guard_flagged(gflags), reinit),
                                       ca.logic_or(ca.logic_or(rejected[0], rejected[1]),
                                                   rejected[2])), **gflags,
        "gate_rejected": rejected,
        "gate_first": ca.if_else(in_motion, first_c, ca.if_else(in_rest, first_b, zeros_y)),
        "reinit": reinit, "reinit_vy": x_new[State.VY],
        "minors": minors, "nis": new["nis"], "nis_dof": new["nis_dof"]})
    return ca.Function(name, [carry_sym, row_sym, const_sym], [carry_next, row_out],
                       ["carry", "row", "consts"], ["carry_next", "row_out"])
