"""Observers on the linear lateral single-track model with IMU offsets, scheduled on vx.

States (vy, yaw_rate, yaw_rate_bias, ay_bias) (:data:`estimators.model.LATERAL_STATES`), input
road-wheel angle, measurements (yaw_rate, ay). The linear model is the Jacobian of the shared
CasADi model (:meth:`estimators.model.SingleTrackModel.lateral_linearisation`) at straight
running, tabulated on a speed grid, so it is safe at low speed for the same reason the model is
(the speed floor in the slip angles). Between grid points every matrix is interpolated linearly;
speeds are clipped to the grid. Integration is forward Euler with sub-steps short enough for the
fastest closed-loop pole.

The offsets are observable through the tyre model (at a given steering history the model fixes
the yaw rate and ay, so what remains is offset); their observer poles are placed slow
(``bias_pole_1_s``) so that transient model error is not taken for an offset. Samples are
checked by :func:`estimators.robust.guard_symbolic`; at rest and reversing the observer does
not integrate (vy is pulled to zero, the yaw rate is zero) and the offsets follow the readings
with the same slow pole, as an ESP learns its sensor offsets at standstill.

The step -- sample guard, start on the first yaw-rate reading, Euler sub-steps of the observer
while driving forward, divergence restart, rest/reverse branch with offset learning, held
inputs, motion gate -- is one symbolic CasADi function (:mod:`estimators.scan`): ``step``
evaluates it on one sample, ``run`` loops it over the record in generated C. The gain schedule
is a table lookup on the held speed (the last reading of ``vx`` that passed the guard), known
before the step: the interpolated matrices enter each sample's row
(:meth:`ScheduledObserver.matrices_along`). A sample whose interval needs ``n_sub`` Euler
sub-steps becomes ``n_sub`` rows, the last one (``final`` = 1) doing everything after the
integration.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace

import casadi as ca
import control
import numpy as np

from estimators.base import Tags
from estimators.codegen import Layout, ScanFunction, compiled_scan
from estimators.model import DEFAULT_VEHICLE, single_track
from estimators.params import SingleTrackParams, load_single_track, vehicle_file
from estimators.robust import (
    FINITE_MAX,
    GUARD_CARRY,
    GUARD_CHANNELS,
    GUARD_FLAGS,
    GUARD_START,
    MAX_SPEED_M_S,
    MOTION_CODE,
    REST_VY_TIME_CONSTANT_S,
    GuardLimits,
    Motion,
    all_of,
    gate_symbolic,
    guard_flagged,
    guard_symbolic,
    record_guard_events,
)
from estimators.scan import ScanEstimator, row_layout
from estimators.validation import Interval

#: Speed grid of the schedule [m/s].
SPEED_GRID_M_S = np.arange(0.0, 70.0 + 1e-9, 0.5)
#: Euler sub-step bound: dt x |fastest closed-loop pole| stays below this.
EULER_MARGIN = 0.5
#: Number of observer states (vy, yaw_rate, yaw_rate_bias, ay_bias) and of measurements.
N_S, N_M = 4, 2
#: Index of each observer state.
VY, R, R_BIAS, AY_BIAS = range(N_S)
#: Bound [m/s] on |vy| beyond which the observer restarts from vy = 0 (recorded in events_).
MAX_ABS_VY_M_S = 25.0


@lru_cache(maxsize=16)
def gain_schedule(vehicle: SingleTrackParams, mu_nominal: float, low_speed_m_s: float,
                  pole_factor: float, bias_pole_1_s: float) -> tuple[np.ndarray, ...]:
    """Matrices ``A, B, C, D, L`` per grid speed, and the largest closed-loop |pole| [1/s].

    ``L`` places the poles of ``A - L C``: the lateral ones at ``pole_factor`` times the
    open-loop poles of the (vy, yaw_rate) model, the two offset poles at ``-bias_pole_1_s`` and
    ``-1.2 bias_pole_1_s`` (python-control's ``place``).

    Returns
    -------
    A, B, C, D, L, pole_max : ndarray
        Shapes (n, 4, 4), (n, 4), (n, 2, 4), (n, 2), (n, 4, 2), (n,).
    """
    model = single_track(vehicle, mu_nominal, low_speed_m_s)
    rows: list[list[np.ndarray]] = [[], [], [], [], [], []]
    for v in SPEED_GRID_M_S:
        a, b, c, d = model.lateral_linearisation(float(v), with_bias=True)
        lateral = pole_factor * np.linalg.eigvals(a[:2, :2])
        poles = np.concatenate([lateral, [-bias_pole_1_s, -1.2 * bias_pole_1_s]])
        gain = np.asarray(control.place(a.T, c.T, poles)).T
        for k, m in enumerate((a, b.ravel(), c, d.ravel(), gain, np.max(np.abs(poles)))):
            rows[k].append(np.asarray(m))
    return tuple(np.asarray(r) for r in rows)


#: The readings of a row, in :attr:`ScheduledObserver.required_channels` order.
CHANNELS = ("steering_wheel_angle", "yaw_rate", "ay", "vx")
ROW = row_layout(len(CHANNELS), {"A": N_S * N_S, "B": N_S, "C": N_M * N_S, "D": N_M,
                                 "L": N_S * N_M})
CARRY = Layout({"x": N_S, "started": 1, "held_delta": 1, "held_speed": 1, **GUARD_CARRY})
CONSTS = Layout({"ratio": 1, "bias_pole": 1, "rho": N_M, "phi": N_M, "sliding": 1,
                 "max_angle": 1, "max_rate": 1, "ay_limit": 1})
OUT = Layout({"y": 2, "flagged": 1, **GUARD_FLAGS, "restart": 1, "diverged": N_S})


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
    row_out = OUT.join({"y": ca.vertcat(x_final[VY], x_final[R]),
                        "flagged": ca.logic_and(final, ca.logic_or(guard_flagged(gflags),
                                                                   restart)), **gflags,
                        "restart": restart, "diverged": x_int})
    return ca.Function(name, [carry_sym, row_sym, const_sym], [carry_next, row_out],
                       ["carry", "row", "consts"], ["carry_next", "row_out"])


_RUNNERS: dict[float, ScanFunction] = {}


def runner(max_abs_vy_m_s: float) -> ScanFunction:
    """The compiled step (one per divergence bound, for every vehicle)."""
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


class ScheduledObserver(ScanEstimator):
    """Shared machinery of the Luenberger and sliding-mode observers.

    Parameters
    ----------
    vehicle : str, Path or SingleTrackParams
        The estimators' vehicle parameters (:func:`estimators.params.load_single_track`).
    mu_nominal : float
        Road friction the model assumes [1].
    pole_factor : float
        Lateral observer poles = this x the model's open-loop poles at the current speed
        (> 1: faster).
    low_speed_m_s : float
        Speed floor of the model's slip angles [m/s].
    bias_pole_1_s : float
        Speed [1/s] of the offset estimates (time constant ``1 / bias_pole_1_s``).

    Attributes
    ----------
    events_ : list of (float, str)
        Rejected samples (start of each run) and restarts.
    rejected_ : Counter
        Channel -> number of samples rejected by the plausibility check.
    x_ : ndarray, shape (4,)
        Current state (vy [m/s], yaw rate [rad/s], yaw-rate offset [rad/s], ay offset
        [m/s^2]).
    """

    required_channels = CHANNELS
    outputs = ("vy", "yaw_rate")
    tags = Tags()
    row_layout = ROW
    out_layout = OUT
    _parameter_constraints = {
        "vehicle": vehicle_file(),
        "mu_nominal": Interval(0, 1.5, closed="right"),
        # Below 1 the observer is slower than the open-loop model; 0 or less is not an observer.
        # Above 50 x the open-loop poles the Euler sub-steps multiply (memory, time) for no
        # gain: the sensors' noise is passed straight through.
        "pole_factor": Interval(0, 50, closed="right"),
        "low_speed_m_s": Interval(0, 10, closed="right"),
        # Slower than 1/60 s-1 cannot follow a bank; faster than 5 s-1 eats the transients.
        "bias_pole_1_s": Interval(0.01, 5.0),
    }

    def __init__(self, vehicle: str | Path | SingleTrackParams = DEFAULT_VEHICLE,
                 mu_nominal: float = 1.0, pole_factor: float = 2.0,
                 low_speed_m_s: float = 1.0, bias_pole_1_s: float = 0.2) -> None:
        self.vehicle = vehicle
        self.mu_nominal = mu_nominal
        self.pole_factor = pole_factor
        self.low_speed_m_s = low_speed_m_s
        self.bias_pole_1_s = bias_pole_1_s

    def _reset(self) -> None:
        params = load_single_track(self.vehicle)
        self.table_ = gain_schedule(params, float(self.mu_nominal), float(self.low_speed_m_s),
                                    float(self.pole_factor), float(self.bias_pole_1_s))
        self.dv_ = float(SPEED_GRID_M_S[1] - SPEED_GRID_M_S[0])
        # One flat row per grid speed: A, B, C, D, L (row-major, the row layout's order) and
        # the largest pole, so one interpolation serves them all.
        self.flat_table_ = np.concatenate([m.reshape(len(SPEED_GRID_M_S), -1)
                                           for m in self.table_], axis=1)
        self.ratio_ = params.steering_ratio
        self.limits_ = GuardLimits.for_vehicle(params)
        super()._reset()

    def carry_layout(self) -> Layout:
        return CARRY

    def _scan(self) -> ScanFunction:
        return runner(MAX_ABS_VY_M_S)

    def _start(self) -> tuple[np.ndarray, np.ndarray]:
        carry = CARRY.values({"x": np.zeros(N_S), "started": 0.0, "held_delta": 0.0,
                              "held_speed": 0.0, **GUARD_START})
        consts = np.zeros(CONSTS.size)
        consts[CONSTS.index("ratio")] = self.ratio_
        consts[CONSTS.index("bias_pole")] = self.bias_pole_1_s
        consts[CONSTS.index("max_angle")] = self.limits_.max_angle
        consts[CONSTS.index("max_rate")] = self.limits_.max_rate
        consts[CONSTS.index("ay_limit")] = self.limits_.ay_limit
        terms = self.switching_terms()
        consts[CONSTS["phi"]] = 1.0  # unused without a switching term, but never a 0 divisor
        if terms is not None:
            consts[CONSTS["rho"]], consts[CONSTS["phi"]] = terms
            consts[CONSTS.index("sliding")] = 1.0
        return carry, consts

    def _substeps(self, t: np.ndarray, z: np.ndarray, dt: np.ndarray
                  ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        held0 = float(self.carry_[CARRY.index("held_speed")])
        speed = held_speeds(z[:, CHANNELS.index("vx")], held0) if len(t) > 1 else (held0,)
        schedule = self.schedule_along(np.asarray(speed, float))
        n_sub = np.maximum(1, np.ceil(dt * schedule[:, -1] / EULER_MARGIN)).astype(np.int64)
        return n_sub, schedule[:, :-1]

    def _record(self, t: float, z: np.ndarray, out: np.ndarray) -> None:
        raw = {ch: float(z[CHANNELS.index(ch)]) for ch in GUARD_CHANNELS}
        record_guard_events(self.limits_, self.events_, self.rejected_, t, raw, out, OUT)
        if out[OUT.index("restart")] > 0:
            state = [float(v) for v in out[OUT["diverged"]]]
            self.events_.append((t, f"restarted: state {state!r}"))

    @property
    def x_(self) -> np.ndarray:
        return self.carried("x")

    @property
    def vy_(self) -> float:
        """Current lateral-velocity estimate [m/s]."""
        return float(self.carry_[CARRY["x"].start + VY])

    @property
    def held_(self) -> list[float]:
        """Held inputs: road-wheel angle [rad], speed [m/s] (zero-order hold)."""
        return [float(self.carry_[CARRY.index("held_delta")]),
                float(self.carry_[CARRY.index("held_speed")])]

    @property
    def started_(self) -> bool:
        """Whether a yaw-rate reading has started the state."""
        return bool(self.carry_[CARRY.index("started")] > 0)

    def schedule_along(self, speeds: np.ndarray) -> np.ndarray:
        """The gain schedule interpolated linearly at ``speeds`` [m/s] (clipped to the grid).

        Returns
        -------
        ndarray, shape (n, 39)
            Per speed: ``A`` (4 x 4), ``B`` (4), ``C`` (2 x 4), ``D`` (2), ``L`` (4 x 2), all
            row-major, then the largest closed-loop |pole| [1/s].
        """
        s = np.minimum(np.maximum(speeds, 0.0) / self.dv_, len(SPEED_GRID_M_S) - 1.000001)
        i = s.astype(np.int64)
        f = (s - i)[:, None]
        m = self.flat_table_
        return m[i] + f * (m[i + 1] - m[i])

    def switching_terms(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(rho, phi)`` of a switching term ``rho tanh(e / phi)`` added to the output error
        (per channel: yaw rate, ay), None without one (Luenberger)."""
        return None
