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
checked by :class:`estimators.robust.SampleGuard`; at rest and reversing the observer does not
integrate (vy is pulled to zero, the yaw rate is zero) and the offsets follow the readings with
the same slow pole, as an ESP learns its sensor offsets at standstill.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path
from typing import ClassVar

import numpy as np
import pandas as pd

from estimators.base import Estimator, Tags, compiled_run_applies, validate_stream
from estimators.model import DEFAULT_VEHICLE, single_track
from estimators.params import SingleTrackParams, load_single_track, vehicle_file
from estimators.robust import Motion, MotionGate, SampleGuard, rest_decay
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
    import control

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


class ScheduledObserver(Estimator):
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
    """

    required_channels = ("steering_wheel_angle", "yaw_rate", "ay", "vx")
    outputs = ("vy", "yaw_rate")
    tags = Tags()
    #: The Python methods the compiled ``run`` mirrors
    #: (:func:`~estimators.base.compiled_run_applies`): a subclass that redefines one of them
    #: takes the step loop.
    compiled_step_logic: ClassVar[tuple[str, ...]] = (
        "_step", "_reset", "correction", "matrices_at", "matrices_along", "switching_terms")
    _parameter_constraints = {
        "vehicle": vehicle_file(),
        "mu_nominal": Interval(0, 1.5, closed="right"),
        # Below 1 the observer is slower than the open-loop model; 0 or less is not an observer.
        "pole_factor": Interval(0, None, closed="neither"),
        "low_speed_m_s": Interval(0, None, closed="neither"),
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
        self.ratio_ = params.steering_ratio
        self.x_ = np.zeros(N_S)
        self.started_ = False  # set by the first yaw-rate reading
        self.held_ = [0.0, 0.0]  # road-wheel angle [rad], vx [m/s]
        self.guard_ = SampleGuard.for_vehicle(params)
        self.gate_ = MotionGate()
        self.events_: list[tuple[float, str]] = self.guard_.events
        self.rejected_ = self.guard_.rejected

    @property
    def vy_(self) -> float:
        """Current lateral-velocity estimate [m/s]."""
        return float(self.x_[VY])

    @vy_.setter
    def vy_(self, value: float) -> None:
        self.x_[VY] = value

    def matrices_at(self, vx: float) -> tuple[np.ndarray, ...]:
        """``A, B, C, D, L, pole_max`` interpolated at speed ``vx`` [m/s]."""
        s = min(max(vx, 0.0) / self.dv_, len(SPEED_GRID_M_S) - 1.000001)
        i = int(s)
        f = s - i
        return tuple(m[i] + f * (m[i + 1] - m[i]) for m in self.table_)

    def matrices_along(self, speeds: np.ndarray) -> tuple[np.ndarray, ...]:
        """:meth:`matrices_at` for many speeds [m/s] at once (the same arithmetic).

        Returns ``A, B, C, D, L, pole_max`` with a leading axis over ``speeds``.
        """
        s = np.minimum(np.maximum(np.asarray(speeds, float), 0.0) / self.dv_,
                       len(SPEED_GRID_M_S) - 1.000001)
        i = s.astype(np.int64)
        f = s - i
        return tuple(m[i] + f.reshape(f.shape + (1,) * (m.ndim - 1)) * (m[i + 1] - m[i])
                     for m in self.table_)

    def correction(self, e: np.ndarray) -> np.ndarray:
        """Output-error signal (yaw_rate, ay) fed through ``L`` (identity for Luenberger)."""
        return e

    def switching_terms(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(rho, phi)`` of a switching term ``rho tanh(e / phi)`` in :meth:`correction`,
        None without one (the compiled batch path's form of :meth:`correction`)."""
        return None

    def run(self, stream: pd.DataFrame) -> pd.DataFrame:
        """Reset, then estimate over a whole stream in one compiled loop.

        Equal to the :meth:`step` loop (outputs, ``events_``, ``rejected_`` and the state
        streaming continues from); see :mod:`estimators.observers_batch` and
        :meth:`estimators.base.Estimator.run`.
        """
        from estimators import observers_batch

        if not compiled_run_applies(self):
            return Estimator.run(self, stream)
        self.validate_params()
        t, z = validate_stream(stream, self.required_channels)
        self.reset()
        out = observers_batch.run_compiled(self, t, z, EULER_MARGIN, MAX_ABS_VY_M_S)
        frame = pd.DataFrame(out, columns=list(self.outputs))
        frame.insert(0, "t", t)
        return frame

    def _step(self, t: float, dt: float, z: tuple[float, ...]) -> tuple[float, ...]:
        swa, r_meas, ay_meas, vx = z
        guard = self.guard_
        vx = guard.vx(t, vx)
        swa = guard.steering(t, swa)
        ay_meas = guard.ay(t, ay_meas)
        r_meas = guard.yaw_rate(t, r_meas, vx)
        delta, speed = self.held_
        x = self.x_
        if not self.started_:  # the first yaw-rate reading starts the state
            if r_meas == r_meas:
                x[R] = r_meas
                self.started_ = True
        elif dt > 0 and self.gate_.motion is Motion.FORWARD:
            a, b, c, d, gain, pmax = self.matrices_at(speed)
            n_sub = max(1, math.ceil(dt * float(pmax) / EULER_MARGIN))
            h = dt / n_sub
            y = np.array([r_meas, ay_meas])
            have = y == y  # missing channels: innovation 0, predict only
            y = np.where(have, y, 0.0)
            for _ in range(n_sub):
                e = np.where(have, y - c @ x - d * delta, 0.0)
                x = x + h * (a @ x + b * delta + gain @ self.correction(e))
            if not (np.all(np.isfinite(x)) and abs(x[VY]) < MAX_ABS_VY_M_S):
                self.events_.append((t, f"restarted: state {x.tolist()!r}"))
                x = np.array([0.0, r_meas if r_meas == r_meas else 0.0, 0.0, 0.0])
            self.x_ = x
        elif dt > 0:  # rest or reverse: nothing integrated
            x[VY] *= rest_decay(dt)
            x[R] = 0.0
            # Offsets are learnt at rest only: reversing, the true yaw rate and ay are not 0.
            k = 0.0 if self.gate_.motion is Motion.REVERSE else 1.0 - math.exp(
                -dt * self.bias_pole_1_s)
            if r_meas == r_meas:  # at rest the true yaw rate and ay are zero
                x[R_BIAS] += k * (r_meas - x[R_BIAS])
            if ay_meas == ay_meas:
                x[AY_BIAS] += k * (ay_meas - x[AY_BIAS])
        # Inputs for the next interval (zero-order hold); missing ones keep their last value.
        if swa == swa:
            self.held_[0] = swa / self.ratio_
        if vx == vx:
            self.held_[1] = vx
        self.gate_.update(vx)
        return (float(self.x_[VY]), float(self.x_[R]))
