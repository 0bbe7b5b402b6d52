"""The symbolic guard and motion gate (the compiled paths' form) decide as the Python ones,
sample by sample, on random readings that cross every threshold."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from estimators.codegen import Layout
from estimators.robust import (
    GUARD_CARRY,
    GUARD_CHANNELS,
    GUARD_FLAGS,
    MOTION_CODE,
    MotionGate,
    SampleGuard,
    gate_symbolic,
    guard_carry_of,
    guard_symbolic,
)

CARRY = Layout(GUARD_CARRY)
FLAGS = Layout(GUARD_FLAGS)


def symbolic_step(guard: SampleGuard) -> ca.Function:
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
    fn = symbolic_step(SampleGuard.generic())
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
