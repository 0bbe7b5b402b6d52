"""Gaussian filters on the single-track model: what the EKF and the UKF share.

Both filters are one :class:`GaussianFilter`; they differ only in :meth:`propagate`, how a
Gaussian ``(x, P)`` is pushed through the discrete model and the measurement model (Jacobians for
the EKF, sigma points for the UKF). The rest, written once here, is the measurement update, the
innovation gate, the adaptation of R, the handling of missing measurements, standstill, the
covariance hygiene and the divergence guard.

The state includes the offsets of the yaw-rate and ay channels (:class:`estimators.model.State`
``YAW_RATE_BIAS``, ``AY_BIAS``; a 1.75 deg road bank puts 0.3 m/s^2 of gravity into ay).

The whole step (propagation, gate, update, adaptation) is one symbolic CasADi graph, compiled
to C once per parameter set (:mod:`estimators.codegen`): a step costs one call. The algebra is
filterpy's (``filterpy.kalman.ExtendedKalmanFilter``, ``UnscentedKalmanFilter`` with
``MerweScaledSigmaPoints``); the tests check the two agree step by step.

``run`` goes further: everything a step does, the Python parts below included, is one symbolic
function looped over the whole record in generated C (:mod:`estimators.gaussian_batch`); the
tests check it equals the ``step`` loop (outputs, events, diagnostics).

Missing measurements: a channel without a finite reading gets mask 0. Its row of the predicted
measurement covariance and of the cross covariance is zeroed and its innovation is 0, so its
gain column is exactly 0: identical to leaving the channel out, with no Python branch.

Gate: a channel whose innovation exceeds ``gate_sigma`` standard deviations of its predicted
innovation (``nu_i^2 > g^2 S_ii``, a chi-square test with one degree of freedom per channel)
is treated as missing for that step and counted (``rejected_``, ``events_``).

Adaptive R (residual-based covariance matching, Mohamed and Schwarz 1999; a bounded
Sage-Husa): for each measured channel ``R_i <- (1 - lam) R_i + lam (eps_i^2 + (H P+ H')_ii)``
with the post-update residual ``eps``, clipped to the bounds of the noise file,
``lam = max(1 / k, dt / adapt_time_constant_s)`` at a channel's ``k``-th reading (the
Sage-Husa weights: a plain average at first, so R is right within a few samples, then a fading
memory). ``E[eps eps'] = R - H P+ H'`` makes this an unbiased
estimate of R that stays positive (the innovation form ``nu^2 - H P- H'`` goes negative while
P is still large after the start). A channel rejected by the gate contributes its innovation
clipped at the gate, ``min(nu_i^2, g^2 S_ii)``: single spikes barely move R, while a channel
that is persistently noisier than R raises R geometrically (each rejected step by up to a
factor ``1 + lam g^2``), so the gate cannot lock a channel out for good.

Standstill and reverse (:mod:`estimators.robust`): vy is pulled to zero, vx follows the
measurement, the yaw rate is zero; at rest the offsets keep being estimated from the readings
(the true yaw rate and ay are zero) by a scalar Kalman update per channel, with a noise estimate
of its own (idle engine vibration is not the noise met while driving). Nothing is integrated
through the model.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Callable, Iterable
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar, Self

import casadi as ca
import numpy as np
import pandas as pd

from estimators.base import Estimator, Tags, compiled_run_applies, validate_stream
from estimators.codegen import compiled
from estimators.kalman_update import gated_adaptive_update, leading_minors, packed
from estimators.model import (
    DEFAULT_VEHICLE,
    N_U,
    N_X,
    N_Y,
    Input,
    Output,
    SingleTrackModel,
    State,
    single_track,
)
from estimators.noise import FilterNoise, available_noise, load_noise, noise_file
from estimators.params import SingleTrackParams, load_single_track, vehicle_file
from estimators.robust import Motion, MotionGate, SampleGuard, rest_decay
from estimators.validation import Boolean, Interval, Nullable, Tuple

_STEP_CACHE: dict[tuple, tuple[ca.Function, dict]] = {}
#: Compiled full steps of the batch path (:mod:`estimators.gaussian_batch`), per graph.
_BATCH_CACHE: dict[tuple, Any] = {}
#: Longest interval [s] integrated in one Runge-Kutta step; longer gaps are split.
MAX_STEP_S = 0.02
#: Gate value that accepts everything (a finite stand-in for infinity in the compiled graph).
NO_GATE = 1e30
#: Std of vy [m/s] and of the yaw rate [rad/s] at rest (the car is not moving sideways).
REST_STD = {State.VY: 0.02, State.YAW_RATE: 0.005}
LOG_2PI = math.log(2.0 * math.pi)
#: (state, output) pairs: each offset and the channel it shifts.
BIAS_OF = ((State.YAW_RATE_BIAS, Output.YAW_RATE), (State.AY_BIAS, Output.AY))


_LOADED: dict[tuple, Any] = {}


def cached_load(loader: Callable[[Any], Any], arg: Any) -> Any:
    """``loader(arg)``, remembered per argument and file modification time.

    Parsing and validating a TOML file costs about a millisecond and a reset reads two; over a
    campaign of short records that is a third of the filter's time. A file edited on disk
    (new modification time) is read again.
    """
    if not isinstance(arg, str | Path):
        return loader(arg)
    path = Path(str(arg))
    try:
        stamp = path.stat().st_mtime_ns if path.is_file() else None
    except OSError:
        stamp = None
    key = (loader, type(arg), str(arg), stamp)
    if key not in _LOADED:
        _LOADED[key] = loader(arg)
    return _LOADED[key]


@lru_cache(maxsize=1)
def _shipped_noise() -> tuple[str, ...]:
    return tuple(available_noise())


class GaussianFilter(Estimator):
    """Base of the EKF and the UKF; see the module docstring.

    Parameters
    ----------
    vehicle : str, Path or SingleTrackParams
        The estimators' vehicle parameters: a shipped name, a TOML path or the parameters
        (:func:`estimators.params.load_single_track`).
    mu_nominal : float
        Road friction the model assumes [1]; never the true one.
    noise : str, Path, FilterNoise or None
        Noise prior, adaptation bounds and gate (:func:`estimators.noise.load_noise`). None:
        the shipped tuning of this filter (``estimators/data/tuning/<name>.toml``, tuned on the
        J-turn training grid, :mod:`estimators.tuning`), or the untuned prior ``default``.
    process_noise : tuple of 5 float, optional
        Override of the process-noise spectral densities in :class:`estimators.model.State`
        order [(m/s)^2/s, (m/s)^2/s, (rad/s)^2/s, (rad/s)^2/s, (m/s^2)^2/s]; ``Q = diag(q) dt``.
    measurement_std : tuple of 3 float, optional
        Override of the prior standard deviations of (yaw_rate [rad/s], ay [m/s^2], vx [m/s]).
    initial_std : tuple of 3 float
        Initial standard deviations of (vx [m/s], vy [m/s], yaw_rate [rad/s]); the offsets'
        come from ``noise``.
    low_speed_m_s : float
        Speed floor of the model's slip angles [m/s].
    max_abs_vy_m_s : float
        Divergence guard: a ``|vy|`` above this [m/s] re-initialises the filter.
    adaptive : bool
        Estimate R from the innovations (else R stays at the prior).

    Attributes
    ----------
    innovation_ : ndarray, shape (3,)
        Last innovation (yaw_rate, ay, vx), 0 where there was no accepted measurement.
    nis_ : float
        Last normalised innovation squared.
    nis_dof_ : int
        Number of channels accepted at the last step (NIS degrees of freedom).
    nis_sum_, nis_dof_sum_ : float, int
        Sums of NIS and of its degrees of freedom over the stream (mean NIS per channel =
        ratio).
    nll_ : float
        Negative log-likelihood of the accepted innovations over the stream (Gaussian).
    r_std_ : ndarray, shape (3,)
        Current (adapted) measurement standard deviations (yaw_rate, ay, vx).
    rejected_ : Counter
        Channel -> number of samples rejected, by the plausibility check or the gate.
    events_ : list of (float, str)
        ``(t, reason)`` of every re-initialisation and every start of a run of rejections.
    motion_ : Motion
        Rest, forward or reverse (:mod:`estimators.robust`).
    """

    required_channels = ("steering_wheel_angle", "ax", "yaw_rate", "ay", "vx")
    outputs = ("vy", "vx", "yaw_rate", "vy_var")
    tags = Tags(gives_covariance=True, gives_nis=True)
    #: The Python methods the compiled ``run`` mirrors
    #: (:func:`~estimators.base.compiled_run_applies`).
    compiled_step_logic: ClassVar[tuple[str, ...]] = (
        "_step", "_reset", "_rest_step", "_initialise", "_outputs", "_adapt_weight",
        "_gate_rejected", "_record_gate_rejection")
    _kind: ClassVar[str] = ""
    #: The step takes the estimated vx as an extra input after :class:`Input` (linear KF).
    _schedules_on_vx: ClassVar[bool] = False
    _parameter_constraints = {
        "vehicle": vehicle_file(),
        "mu_nominal": Interval(0, 1.5, closed="right"),
        "noise": Nullable(noise_file()),
        # Spectral densities may be 0 (a state without process noise), never negative.
        "process_noise": Nullable(Tuple(N_X, Interval(0, None, closed="left"))),
        # 0 would make the innovation covariance singular when a channel is missing.
        "measurement_std": Nullable(Tuple(N_Y, Interval(0, None, closed="neither"))),
        "initial_std": Tuple(3, Interval(0, None, closed="neither")),
        "low_speed_m_s": Interval(0, None, closed="neither"),
        "max_abs_vy_m_s": Interval(0, None, closed="neither"),
        "adaptive": Boolean(),
    }

    def __init__(
        self,
        vehicle: str | Path | SingleTrackParams = DEFAULT_VEHICLE,
        mu_nominal: float = 1.0,
        noise: str | Path | FilterNoise | None = None,
        process_noise: tuple[float, float, float, float, float] | None = None,
        measurement_std: tuple[float, float, float] | None = None,
        initial_std: tuple[float, float, float] = (1.0, 1.0, 0.1),
        low_speed_m_s: float = 1.0,
        max_abs_vy_m_s: float = 25.0,
        adaptive: bool = True,
    ) -> None:
        self.vehicle = vehicle
        self.mu_nominal = mu_nominal
        self.noise = noise
        self.process_noise = process_noise
        self.measurement_std = measurement_std
        self.initial_std = initial_std
        self.low_speed_m_s = low_speed_m_s
        self.max_abs_vy_m_s = max_abs_vy_m_s
        self.adaptive = adaptive

    # --- what subclasses define ------------------------------------------------------------
    def propagate(self, fd: ca.Function, h: ca.Function, x, p, u_prev, u, dt, q):
        """Push ``N(x, P)`` through the model (symbolically).

        Returns ``(x_prior, P_prior, y_pred, P_yy, P_xy)``, ``P_yy`` without the measurement
        noise.
        """
        raise NotImplementedError

    def build_step(self, model: SingleTrackModel) -> ca.Function:
        """The symbolic step on ``model`` (EKF, UKF: its discrete model and output)."""
        return self.step_function(model.discrete, model.h)

    # --- the shared step ---------------------------------------------------------------
    def step_function(self, fd: ca.Function, h: ca.Function) -> ca.Function:
        """The symbolic filter step for discrete model ``fd(x, u, dt)`` and output ``h(x, u)``.

        Inputs ``x, P, u_prev, u, dt, z, mask, q, r_var, gate2, lam, r_lo, r_hi``; outputs
        ``x_new, P_new, innovation, nis, minors, accepted, r_var_new, log_det_s``. ``gate2`` is the
        squared gate per channel (:data:`NO_GATE` accepts all), ``lam`` the adaptation weight
        per channel (0: R fixed).
        """
        n_x, n_u, n_y = fd.size1_in(0), fd.size1_in(1), h.size1_out(0)
        x = ca.SX.sym("x", n_x)
        p = ca.SX.sym("P", n_x, n_x)
        u_prev = ca.SX.sym("u_prev", n_u)
        u = ca.SX.sym("u", n_u)
        dt = ca.SX.sym("dt")
        z = ca.SX.sym("z", n_y)
        mask = ca.SX.sym("mask", n_y)
        q = ca.SX.sym("q", n_x)
        r_var = ca.SX.sym("r_var", n_y)
        gate2 = ca.SX.sym("gate2", n_y)
        lam = ca.SX.sym("lam", n_y)
        r_lo = ca.SX.sym("r_lo", n_y)
        r_hi = ca.SX.sym("r_hi", n_y)
        x_pr, p_pr, y_pred, p_yy, p_xy = self.propagate(fd, h, x, p, u_prev, u, dt, q)
        x_new, p_new, nu, nis, accepted, r_new, log_det = gated_adaptive_update(
            x_pr, p_pr, y_pred, p_yy, p_xy, z, mask, r_var, gate2, lam, r_lo, r_hi)
        names_in = ["x", "P", "u_prev", "u", "dt", "z", "mask", "q", "r_var", "gate2", "lam",
                    "r_lo", "r_hi"]
        return ca.Function(
            f"{self._kind}_step",
            [x, p, u_prev, u, dt, z, mask, q, r_var, gate2, lam, r_lo, r_hi],
            [x_new, p_new, nu, nis, leading_minors(p_new), accepted, r_new, log_det],
            names_in,
            ["x_new", "P_new", "innovation", "nis", "minors", "accepted", "r_var_new",
             "log_det_s"],
        )

    def _graph_key(self) -> tuple:
        """The parameters the symbolic step depends on (the cache key of its graph)."""
        return (cached_load(load_single_track, self.vehicle), float(self.mu_nominal),
                float(self.low_speed_m_s))

    def identity(self) -> dict[str, Any]:
        """The declared files' contents (the single-track parameters), and the noise file in
        use: the shipped tuning when ``noise`` is None."""
        return {**super().identity(), "noise": noise_file().contents(self.resolved_noise())}

    def resolved_noise(self) -> FilterNoise:
        """The noise file in use: learnt by :meth:`fit`, else ``noise``, else the shipped one."""
        fitted = getattr(self, "noise_", None)
        if fitted is not None:
            return fitted
        if self.noise is not None:
            return cached_load(load_noise, self.noise)
        return cached_load(load_noise, self._kind if self._kind in _shipped_noise() else "default")

    def fit(self, streams: Iterable[pd.DataFrame],
            truths: Iterable[pd.DataFrame] | None = None) -> Self:
        """Tune the process noise on ``streams`` by maximum likelihood (:mod:`estimators.tuning`).

        The filter's own shipped tuning (or ``noise``) is the starting point; truths are not
        needed (and not used). Afterwards ``noise_`` holds the tuned noise file.

        Parameters
        ----------
        streams : iterable of DataFrame
            Sensor streams (``t`` plus :attr:`required_channels`), e.g. a user's own logs.
        truths : iterable of DataFrame, optional
            Ignored.
        """
        from estimators.tuning import tune_process_noise

        self.validate_params()
        streams = list(streams)
        params = self.get_params()

        def make(noise: FilterNoise) -> GaussianFilter:
            return type(self)(**{**params, "noise": noise})

        self.noise_ = None
        prior = self.resolved_noise()
        tuned, self.tuning_ = tune_process_noise(make, prior, streams)
        self.noise_ = dataclasses.replace(tuned, source=(
            f"fit: maximum likelihood on {len(streams)} user stream(s) from "
            f"{prior.source or 'the prior'}; parameters {params!r}"))
        return self

    def _reset(self) -> None:
        params = cached_load(load_single_track, self.vehicle)
        noise = self.resolved_noise()
        model = single_track(params, self.mu_nominal, self.low_speed_m_s)
        key = (type(self), self._graph_key())
        if key not in _STEP_CACHE:
            _STEP_CACHE[key] = packed(self.build_step(model))
        self.fn_ = compiled(_STEP_CACHE[key][0])
        self.layout_ = _STEP_CACHE[key][1]
        lay = self.layout_
        w = self.fn_.inputs[0][:, 0]
        q = noise.process_noise if self.process_noise is None else self.process_noise
        w[lay["q"]] = np.asarray(q, float)
        std = noise.measurement_std if self.measurement_std is None else self.measurement_std
        w[lay["r_var"]] = np.asarray(std, float) ** 2
        lo, hi = (np.asarray(b, float) ** 2 for b in noise.std_bounds)
        # An explicit prior outside the file's bounds widens them: the prior is always allowed.
        w[lay["r_lo"]] = np.minimum(lo, w[lay["r_var"]])
        w[lay["r_hi"]] = np.maximum(hi, w[lay["r_var"]])
        w[lay["gate2"]] = noise.gate_sigma**2
        self.adapt_tau_s_ = noise.adapt_time_constant_s
        p0 = np.zeros(N_X)
        p0[[State.VX, State.VY, State.YAW_RATE]] = np.asarray(self.initial_std, float) ** 2
        p0[State.YAW_RATE_BIAS] = noise.initial_yaw_rate_bias_std_rad_s**2
        p0[State.AY_BIAS] = noise.initial_ay_bias_std_m_s2**2
        self.p0_ = np.diag(p0).ravel(order="F")
        w[lay["P"]] = self.p0_
        w[lay["u"]] = 0.0
        self.ratio_ = model.params.steering_ratio
        self.guard_ = SampleGuard.for_vehicle(params)
        self.gate_ = MotionGate()
        self.started_ = False
        self.resting_ = False
        self.nis_ = 0.0
        self.nis_dof_ = 0
        self.nll_ = 0.0
        self.nis_sum_ = 0.0
        self.nis_dof_sum_ = 0
        self.rejected_: Counter[str] = self.guard_.rejected
        self.events_: list[tuple[float, str]] = self.guard_.events
        self._gated_run = [False] * N_Y
        self.n_adapted_ = [0] * N_Y
        # At rest the readings are idle vibration, not the noise met while driving: a noise
        # estimate of its own, used only for the offsets learnt at rest.
        self.rest_r_var_ = w[lay["r_var"]].copy()
        self.n_rest_ = [0] * N_Y

    @property
    def innovation_(self) -> np.ndarray:
        return self.fn_.outputs[0][self.layout_["out_innovation"], 0].copy()

    @property
    def x_(self) -> np.ndarray:
        """Current state estimate (see :class:`estimators.model.State`)."""
        return self.fn_.inputs[0][self.layout_["x"], 0].copy()

    @property
    def P_(self) -> np.ndarray:
        """Current covariance, shape (5, 5)."""
        return self.fn_.inputs[0][self.layout_["P"], 0].reshape(N_X, N_X, order="F").copy()

    @property
    def r_std_(self) -> np.ndarray:
        return np.sqrt(self.fn_.inputs[0][self.layout_["r_var"], 0])

    @property
    def motion_(self) -> Motion:
        return self.gate_.motion

    def _step(self, t: float, dt: float, z: tuple[float, ...]) -> tuple[float, ...]:
        swa, ax, yaw_rate, ay, vx = z
        guard = self.guard_
        vx = guard.vx(t, vx)
        swa = guard.steering(t, swa)
        ay = guard.ay(t, ay)
        yaw_rate = guard.yaw_rate(t, yaw_rate, vx)
        lay = self.layout_
        w = self.fn_.inputs[0][:, 0]
        w[lay["u_prev"]] = w[lay["u"]]
        # A missing input is held at its last value.
        if swa == swa:
            w[lay["u"].start + Input.ROAD_WHEEL_ANGLE] = swa / self.ratio_
        if ax == ax:
            w[lay["u"].start + Input.AX] = ax
        if self._schedules_on_vx:
            # The scheduling speed, an extra input: the filtered vx (a gated state), not the raw
            # reading, so a spike in the speed channel never reaches the matrices.
            w[lay["u"].start + N_U] = w[lay["x"].start + State.VX]
        meas = (yaw_rate, ay, vx)
        motion = self.gate_.update(vx)
        if not self.started_:  # first sample: start from what is measured
            self._initialise(meas)
            self.started_ = True
            return self._outputs(w)
        if motion is not Motion.FORWARD:
            # Offsets are learnt at rest only: reversing, the true yaw rate and ay are not 0.
            self._rest_step(t, dt, meas if motion is Motion.REST else (math.nan,) * 2 + (vx,))
            self.resting_ = True
            return self._outputs(w)
        if self.resting_ and vx == vx:
            # Moving off: vx starts from its reading (as at rest), not from the last rest value.
            w[lay["x"].start + State.VX] = vx
        self.resting_ = False
        z0, m0 = lay["z"].start, lay["mask"].start
        n_sub = max(1, math.ceil(dt / MAX_STEP_S - 1e-9))
        w[lay["dt"]] = dt / n_sub
        w[lay["mask"]] = 0.0
        w[lay["lam"]] = 0.0
        out = self.fn_.outputs[0][:, 0]
        state, out_state = lay["state"], lay["out_state"]
        for _ in range(n_sub - 1):  # a gap in the time stamps: predict only
            self.fn_.call()
            w[state] = out[out_state]
        lam0 = lay["lam"].start
        for i, v in enumerate(meas):
            if v == v:  # not NaN (non-finite readings arrive as NaN)
                w[z0 + i] = v
                w[m0 + i] = 1.0
                w[lam0 + i] = self._adapt_weight(i, dt)
        self.fn_.call()
        o = out.tolist()
        self.nis_ = o[lay["out_nis"]]
        acc = lay["out_accepted"].start
        dof = 0
        for i in range(N_Y):
            if w[m0 + i] > 0:
                if o[acc + i] > 0:
                    dof += 1
                    self._gated_run[i] = False
                else:
                    self._gate_rejected(t, i, meas[i])
        self.nis_dof_ = dof
        if dof:
            # Negative log-likelihood of the accepted innovations (the tuning objective).
            self.nll_ += 0.5 * (dof * LOG_2PI + o[lay["out_log_det_s"].start] + self.nis_)
            self.nis_sum_ += self.nis_
            self.nis_dof_sum_ += dof
        mn = lay["out_minors"]
        vy = o[lay["out_state"].start + State.VY]
        if all(o[k] > 0 for k in range(mn.start, mn.stop)) and (
            abs(vy) < self.max_abs_vy_m_s and all(map(math.isfinite, o))
        ):
            w[state] = out[out_state]
            if self.adaptive:
                w[lay["r_var"]] = out[lay["out_r_var_new"]]
        else:
            self.events_.append((t, f"re-initialised: vy={vy!r}, minors={o[mn]!r}"))
            self._initialise(meas)
        return self._outputs(w)

    def _adapt_weight(self, channel: int, dt: float) -> float:
        """Sage-Husa weight of a channel's next reading: 1/k at first, then dt / tau."""
        if not self.adaptive:
            return 0.0
        self.n_adapted_[channel] += 1
        return max(1.0 / self.n_adapted_[channel], min(dt / self.adapt_tau_s_, 1.0))

    def _gate_rejected(self, t: float, channel: int, value: float) -> None:
        self._record_gate_rejection(t, channel, value, not self._gated_run[channel])
        self._gated_run[channel] = True

    def _record_gate_rejection(self, t: float, channel: int, value: float,
                               first: bool) -> None:
        """Count a gate rejection; the ``first`` of a run of them is also an event."""
        name = Output(channel).name.lower()
        self.rejected_[name] += 1
        if first:
            self.events_.append((t, f"{name} gated: innovation beyond the gate (value "
                                    f"{value:.4g})"))

    # --- the compiled batch path -----------------------------------------------------------
    def run(self, stream: pd.DataFrame) -> pd.DataFrame:
        """Reset, then estimate over a whole stream in one compiled loop.

        Equal to the :meth:`step` loop (outputs, ``events_``, ``rejected_``, diagnostics and
        the state streaming continues from), but the whole step runs in generated C
        (:mod:`estimators.gaussian_batch`). See :meth:`estimators.base.Estimator.run`.
        Afterwards ``run_diagnostics_`` holds, per sample, what :meth:`diagnostics` gives
        after that sample's ``step`` (columns ``nis``, ``nis_dof``), so a caller that records
        the NIS needs no step loop. A subclass that redefines the Python step logic
        (:attr:`compiled_step_logic`) takes the step loop instead and leaves no
        ``run_diagnostics_``.
        """
        if not compiled_run_applies(self):
            self.__dict__.pop("run_diagnostics_", None)
            return Estimator.run(self, stream)
        self.validate_params()
        t, z = validate_stream(stream, self.required_channels)
        self.reset()
        out, diag = self._run_compiled(t, z)
        frame = pd.DataFrame(out, columns=list(self.outputs))
        frame.insert(0, "t", t)
        self.run_diagnostics_ = pd.DataFrame(diag, columns=["nis", "nis_dof"])
        return frame

    def _run_compiled(self, t: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance over samples ``t``, ``z`` (after :meth:`reset` or earlier steps).

        Returns the outputs and the (nis, nis_dof) after each sample.
        """
        from estimators import gaussian_batch

        key = (type(self), self._graph_key())
        if key not in _BATCH_CACHE:
            params = cached_load(load_single_track, self.vehicle)
            model = single_track(params, self.mu_nominal, self.low_speed_m_s)
            _BATCH_CACHE[key] = gaussian_batch.BatchRunner(self, self.build_step(model))
        return gaussian_batch.run_compiled(self, _BATCH_CACHE[key], t, z, MAX_STEP_S)

    def _rest_step(self, t: float, dt: float, meas: tuple[float, float, float]) -> None:
        """At rest or reversing: no model; vy -> 0, offsets from the readings (if any)."""
        lay = self.layout_
        w = self.fn_.inputs[0][:, 0]
        x0, p0 = lay["x"].start, lay["P"].start
        p = w[lay["P"]].reshape(N_X, N_X, order="F").copy()
        w[x0 + State.VY] *= rest_decay(dt)
        w[x0 + State.YAW_RATE] = 0.0
        if meas[Output.VX] == meas[Output.VX]:
            w[x0 + State.VX] = meas[Output.VX]
        # The motion states decouple from the offsets: their uncertainty is that of rest.
        keep = p[State.YAW_RATE_BIAS:, State.YAW_RATE_BIAS:].copy()
        p[:, :] = 0.0
        p[State.YAW_RATE_BIAS:, State.YAW_RATE_BIAS:] = keep
        p[State.VX, State.VX] = w[lay["r_var"].start + Output.VX]
        for s, std in REST_STD.items():
            p[s, s] = std**2
        q = w[lay["q"]]
        r_var = self.rest_r_var_
        gate2 = w[lay["gate2"].start]
        for b, o in BIAS_OF:
            p[b, b] += q[b] * dt
            z = meas[o]
            if z != z:
                continue
            nu = z - w[x0 + b]  # the true yaw rate and ay are zero at rest
            s = p[b, b] + r_var[o]
            if nu * nu > gate2 * s:
                self._gate_rejected(t, int(o), z)
                contribution = gate2 * s  # clipped at the gate, as in the moving step
            else:
                self._gated_run[o] = False
                k = p[b, b] / s
                w[x0 + b] += k * nu
                p[b, b] *= 1.0 - k
                contribution = (z - w[x0 + b]) ** 2 + p[b, b]  # residual^2 + H P+ H'
            if self.adaptive:
                self.n_rest_[o] += 1
                lam = max(1.0 / self.n_rest_[o], min(dt / self.adapt_tau_s_, 1.0))
                matched = (1 - lam) * r_var[o] + lam * contribution
                lo, hi = w[lay["r_lo"].start + o], w[lay["r_hi"].start + o]
                r_var[o] = min(max(matched, lo), hi)
        w[p0:p0 + N_X * N_X] = p.ravel(order="F")
        self.nis_, self.nis_dof_ = 0.0, 0

    def _initialise(self, meas: tuple[float, float, float]) -> None:
        lay = self.layout_
        w = self.fn_.inputs[0][:, 0]
        x = w[lay["x"]].copy()
        yaw_rate, _, vx = meas
        x[State.VX] = vx if vx == vx else 0.0
        x[State.VY] = 0.0
        x[State.YAW_RATE] = yaw_rate - x[State.YAW_RATE_BIAS] if yaw_rate == yaw_rate else 0.0
        if not self.started_:
            x[State.YAW_RATE_BIAS] = x[State.AY_BIAS] = 0.0
        # A re-initialisation keeps the offsets learnt so far (they did not diverge with vy).
        w[lay["x"]] = x
        w[lay["P"]] = self.p0_

    def _outputs(self, w: np.ndarray) -> tuple[float, ...]:
        lay = self.layout_
        x0, p0 = lay["x"].start, lay["P"].start
        return (float(w[x0 + State.VY]), float(w[x0 + State.VX]),
                float(w[x0 + State.YAW_RATE]), float(w[p0 + State.VY * (N_X + 1)]))
