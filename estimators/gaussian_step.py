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
from estimators.model import MU, N_U, N_X, N_Y, Input, Output, State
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
#: The friction-adaptive filter's extra fields (:func:`full_step` with ``friction``): carried
#: (the measured excitation integral of the envelope, how long vy has been held at the
#: envelope, whether a spin is flagged), constants (the envelope, the friction state's bounds,
#: the utilisation schedule of Q) and per-sample flags.
FRICTION_CARRY = {"budget": 1, "held_s": 1, "held": 1, "spin": 1}
FRICTION_CONSTS = {"x0": N_X + 1, "tan_beta_max": 1, "envelope_margin": 1, "mu_lo": 1,
                   "mu_hi": 1, "mu_var_hi": 1, "q_util_gain": 1, "q_mu_util": 1,
                   "learn_lo": 1, "learn_hi": 1, "util_mu_ref": 1, "spin_hold_s": 1}
FRICTION_FLAGS = {"held": 1, "held_first": 1, "spin_first": 1, "held_vy": 1}


def out_layout(friction: bool = False) -> Layout:
    """Per-sample outputs: ``y`` (vy, vx, yaw rate, var vy[, mu, var mu]) and the flags."""
    n_x = N_X + int(friction)
    return Layout({"y": 6 if friction else 4, "flagged": 1, **GUARD_FLAGS,
                   "gate_rejected": N_Y, "gate_first": N_Y, "reinit": 1, "reinit_vy": 1,
                   "minors": n_x, "nis": 1, "nis_dof": 1,
                   **(FRICTION_FLAGS if friction else {})})


def carry_layout(n_u: int, friction: bool = False) -> Layout:
    """Fields carried from sample to sample (``n_u`` inputs of the filter's step)."""
    n_x = N_X + int(friction)
    return Layout({"x": n_x, "P": n_x * n_x, "u": n_u, "r_var": N_Y, "rest_r_var": N_Y,
                   "n_adapted": N_Y, "n_rest": N_Y, **GUARD_CARRY, "started": 1,
                   "resting": 1, "gated_run": N_Y, "nll": 1, "nis_sum": 1, "nis_dof_sum": 1,
                   "nis": 1, "nis_dof": 1, "innovation": N_Y, "in_sub": 1, "sched_speed": 1,
                   **(FRICTION_CARRY if friction else {})})


def consts_layout(friction: bool = False) -> Layout:
    """The constants of a stream (noise, bounds, gate, initial covariance, limits)."""
    n_x = N_X + int(friction)
    return Layout({"q": n_x, "r_lo": N_Y, "r_hi": N_Y, "gate2": 1, "p0": n_x * n_x,
                   "ratio": 1, "tau": 1, "max_abs_vy": 1, "adaptive": 1,
                   **(FRICTION_CONSTS if friction else {})})


OUT = out_layout()
CONSTS = consts_layout()


def _not(c):
    return ca.logic_not(c)


def full_step(step: ca.Function, guard: GuardLimits, n_u: int, schedules_on_vx: bool,
              name: str, friction: bool = False,
              utilisation: ca.Function | None = None) -> ca.Function:
    """The symbolic full step ``(carry, row, consts) -> (carry_next, row_out)``.

    ``step`` is the filter's propagation and gated adaptive update
    (:meth:`GaussianFilter.step_function`); ``guard`` gives the plausibility limits. With
    ``friction`` (the friction-adaptive filter, :mod:`estimators.friction`) the state has the
    road friction :data:`estimators.model.MU` after the offsets, and the step adds:

    * the friction state held within ``[mu_lo, mu_hi]`` and its variance at most
      ``mu_var_hi`` (the row and column of P scaled, which keeps P positive definite);
    * the tyre utilisation ``u`` of the estimate before the sample (``utilisation``, the
      model's :attr:`estimators.model.SingleTrackModel.utilisation`: linear force demand over
      the available peak, at the friction estimate or ``util_mu_ref`` if lower), clipped at
      2, which schedules
    * process noise: ``q_vy, q_r (1 + q_util_gain u^2)`` (the model's error grows towards the
      limit) and ``q_mu (1 + q_mu_util u^2)`` (friction changes are seen only where the
      tyres work);
    * a partial update of the friction (Brink's partial-update Kalman filter): the update's
      change of mu is taken with weight ``beta = clip((u - learn_lo) / (learn_hi -
      learn_lo), 0, 1)``, ``P+ = G P_kf G + (1 - beta)^2 P-_mumu e e'`` (``G = diag(1, ...,
      beta)``): in the linear range, where the tyre force hardly depends on friction, the
      model's other errors are not taken for a friction change;
    * the kinematic envelope as a state constraint: ``|vy| <= envelope_margin +
      min(tan_beta_max |vx|, integral of |ay - r vx| dt)`` (measured readings), imposed by
      projecting the estimate onto the bound along its covariance
      (``x <- x - P e (vy - bound) / P_vy,vy``; P kept: conservative), each run of held
      samples an event; ``spin_hold_s`` at the bound in a row flags a spin (an event).
    """
    lay = carry_layout(n_u, friction)
    n_x = N_X + int(friction)
    consts = consts_layout(friction)
    out_lay = out_layout(friction)
    carry_sym, row_sym, const_sym = lay.symbol("carry"), ROW.symbol("row"), consts.symbol("c")
    c, r, k = lay.split(carry_sym), ROW.split(row_sym), consts.split(const_sym)
    t, dt, dt_sub, final = r["t"], r["dt"], r["h"], r["final"]
    value = {ch: r["value"][i] for i, ch in enumerate(CHANNELS)}
    ok = {ch: r["ok"][i] for i, ch in enumerate(CHANNELS)}
    passed, guard_next, gflags = guard_symbolic(guard, c, t, value, ok)
    swa_ok, vx_ok = passed["steering_wheel_angle"], passed["vx"]
    yaw_ok, ay_ok = passed["yaw_rate"], passed["ay"]
    vx, yaw, ay = value["vx"], value["yaw_rate"], value["ay"]
    x, p = c["x"], ca.reshape(c["P"], n_x, n_x)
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
    p0 = ca.reshape(k["p0"], n_x, n_x)

    def initialise(x_from, started):
        xi = ca.SX(x_from)
        xi[State.VX] = ca.if_else(vx_ok, vx, 0.0)
        xi[State.VY] = 0.0
        xi[State.YAW_RATE] = ca.if_else(yaw_ok, yaw - x_from[State.YAW_RATE_BIAS], 0.0)
        if not started:
            xi[State.YAW_RATE_BIAS] = 0.0
            xi[State.AY_BIAS] = 0.0
            if friction:
                xi[MU] = k["x0"][MU]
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
    pb = ca.SX.zeros(n_x, n_x)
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
    q = k["q"]
    if friction:
        # Utilisation at the estimated friction, but never below what a road of util_mu_ref
        # would give: a friction estimate too high (a dry-road start on ice) must not hide
        # that the tyres work.
        x_u = ca.SX(x0)
        x_u[MU] = ca.fmin(x0[MU], k["util_mu_ref"])
        util = ca.fmin(utilisation(x_u, u_new), 2.0)
        grow = 1.0 + k["q_util_gain"] * util * util
        q = ca.SX(k["q"])
        q[State.VY] = k["q"][State.VY] * grow
        q[State.YAW_RATE] = k["q"][State.YAW_RATE] * grow
        q[MU] = k["q"][MU] * (1.0 + k["q_mu_util"] * util * util)
    x_new, p_new, nu, nis, minors, accepted, r_new, log_det = step(
        x0, ca.reshape(c["P"], n_x, n_x), c["u"], u_new, dt_sub, z_in, mask, q, c["r_var"],
        k["gate2"] * ca.SX.ones(N_Y), lam_c, k["r_lo"], k["r_hi"])
    took = [ca.logic_and(mask[i], accepted[i] > 0) for i in range(N_Y)]
    rej_c = ca.vertcat(*[ca.logic_and(mask[i], _not(accepted[i] > 0)) for i in range(N_Y)])
    first_c = ca.vertcat(*[ca.logic_and(rej_c[i], _not(c["gated_run"][i])) for i in range(N_Y)])
    gated_c = ca.vertcat(*[ca.if_else(mask[i], rej_c[i], c["gated_run"][i])
                           for i in range(N_Y)])
    dof = took[0] + took[1] + took[2]
    outs = ca.vertcat(x_new, ca.vec(p_new), nu, nis, minors, accepted, r_new, log_det)
    finite = all_of(*[ca.fabs(outs[i]) <= FINITE_MAX for i in range(outs.numel())])
    healthy = all_of(*[minors[i] > 0 for i in range(n_x)],
                   ca.fabs(x_new[State.VY]) < k["max_abs_vy"], finite)
    some = dof > 0
    extra: dict = {}
    held = held_first = spin_first = 0.0
    vy_update = x_new[State.VY]
    if friction:
        beta = ca.fmin(ca.fmax((util - k["learn_lo"]) / (k["learn_hi"] - k["learn_lo"]), 0.0),
                       1.0)
        gain = ca.SX.ones(n_x)
        gain[MU] = beta
        prior_var = p[MU, MU] + q[MU] * dt_sub
        x_new = ca.SX(x_new)
        x_new[MU] = x0[MU] + beta * (x_new[MU] - x0[MU])
        p_new = ca.diag(gain) @ p_new @ ca.diag(gain)
        p_new[MU, MU] = p_new[MU, MU] + (1.0 - beta) ** 2 * prior_var
        x_new, p_new, extra, (held, held_first, spin_first) = _friction_limits(
            x_new, p_new, c, k, dt, final, value, passed)
    moving = dict(
        base, x=ca.if_else(healthy, x_new, initialise(x0, True)),
        P=ca.if_else(healthy, ca.vec(p_new), ca.vec(p0)), **extra,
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
    p_next = ca.reshape(new["P"], n_x, n_x)
    y = ca.vertcat(new["x"][State.VY], new["x"][State.VX], new["x"][State.YAW_RATE],
                   p_next[State.VY, State.VY])
    if friction:
        y = ca.vertcat(y, new["x"][MU], p_next[MU, MU])
    in_motion = all_of(started, forward)
    in_rest = all_of(started, _not(forward))
    rejected = ca.if_else(in_motion, rej_c, ca.if_else(in_rest, rej_b, zeros_y))
    reinit = ca.logic_and(in_motion, _not(healthy))
    flagged = ca.logic_or(ca.logic_or(guard_flagged(gflags), reinit),
                          ca.logic_or(ca.logic_or(rejected[0], rejected[1]), rejected[2]))
    flags: dict = {}
    if friction:
        held_first = ca.logic_and(in_motion, held_first)
        spin_first = ca.logic_and(in_motion, spin_first)
        flagged = ca.logic_or(flagged, ca.logic_or(held_first, spin_first))
        flags = {"held": ca.logic_and(in_motion, held), "held_first": held_first,
                 "spin_first": spin_first, "held_vy": vy_update}
    row_out = out_lay.join({
        "y": y, "flagged": flagged, **gflags, **flags,
        "gate_rejected": rejected,
        "gate_first": ca.if_else(in_motion, first_c, ca.if_else(in_rest, first_b, zeros_y)),
        "reinit": reinit, "reinit_vy": x_new[State.VY],
        "minors": minors, "nis": new["nis"], "nis_dof": new["nis_dof"]})
    return ca.Function(name, [carry_sym, row_sym, const_sym], [carry_next, row_out],
                       ["carry", "row", "consts"], ["carry_next", "row_out"])


def _friction_limits(x, p, c, k, dt, final, value, passed):
    """The friction filter's bounds on its estimate after an update (see :func:`full_step`).

    Returns the state and covariance, the carried fields, and the flags (held at the
    envelope, first of a run of held samples, first sample of a spin).
    """
    x = ca.SX(x)
    p = ca.SX(p)
    # Friction within its bounds; its variance capped by scaling its row and column.
    x[MU] = ca.fmin(ca.fmax(x[MU], k["mu_lo"]), k["mu_hi"])
    scale = ca.sqrt(ca.fmin(1.0, k["mu_var_hi"] / ca.fmax(p[MU, MU], 1e-300)))
    d = ca.SX.ones(N_X + 1)
    d[MU] = scale
    p = ca.diag(d) @ p @ ca.diag(d)
    # The kinematic envelope on the measured readings (a missing one adds nothing).
    vx_m = ca.if_else(passed["vx"], value["vx"], x[State.VX])
    excite = ca.if_else(ca.logic_and(passed["ay"], passed["yaw_rate"]),
                        ca.fabs(value["ay"] - value["yaw_rate"] * vx_m), 0.0)
    budget = c["budget"] + ca.if_else(final, excite * dt, 0.0)
    bound = k["envelope_margin"] + ca.fmin(k["tan_beta_max"] * ca.fabs(vx_m), budget)
    vy = x[State.VY]
    over = ca.fabs(vy) > bound
    target = ca.if_else(vy > 0, bound, -bound)
    shift = ca.if_else(over, vy - target, 0.0)
    # Projection along the covariance: the states correlated with vy move with it.
    x = x - p[:, State.VY] / ca.fmax(p[State.VY, State.VY], 1e-300) * shift
    x[State.VY] = ca.if_else(over, target, x[State.VY])
    x[MU] = ca.fmin(ca.fmax(x[MU], k["mu_lo"]), k["mu_hi"])
    held_first = ca.logic_and(over, c["held"] < 0.5)
    held_s = ca.if_else(over, c["held_s"] + dt, 0.0)
    spin = ca.logic_and(held_s >= k["spin_hold_s"], k["spin_hold_s"] > 0)
    spin_first = ca.logic_and(spin, c["spin"] < 0.5)
    carried = {"budget": budget, "held_s": held_s, "held": ca.if_else(over, 1.0, 0.0),
               "spin": ca.if_else(spin, 1.0, ca.if_else(over, c["spin"], 0.0))}
    return x, p, carried, (over, held_first, spin_first)
