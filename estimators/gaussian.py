"""Gaussian filters on the single-track model: what the EKF and the UKF share.

Both filters are one :class:`GaussianFilter`; they differ only in :meth:`propagate`, how a
Gaussian ``(x, P)`` is pushed through the discrete model and the measurement model (Jacobians for
the EKF, sigma points for the UKF). The rest, written once here, is the measurement update, the
innovation gate, the adaptation of R, the handling of missing measurements, standstill, the
covariance hygiene and the divergence guard.

The state includes the offsets of the yaw-rate and ay channels (:class:`estimators.model.State`
``YAW_RATE_BIAS``, ``AY_BIAS``; a 1.75 deg road bank puts 0.3 m/s^2 of gravity into ay).

The filter's update (propagation, gate, update, adaptation) is one symbolic CasADi graph
(:meth:`GaussianFilter.step_function`); its algebra is filterpy's
(``filterpy.kalman.ExtendedKalmanFilter``, ``UnscentedKalmanFilter`` with
``MerweScaledSigmaPoints``), and the tests check the two agree step by step. Everything else a
sample meets (plausibility guard, motion gate, standstill, first sample, divergence guard, NIS
and likelihood sums) is written around it once, symbolically, in
:func:`estimators.gaussian_step.full_step`: the filter's one step, compiled to C once per
parameter set, evaluated by ``step`` on one sample and looped over a record by ``run``
(:mod:`estimators.scan`).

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
through the model. A re-initialisation (divergence guard) keeps the offsets learnt so far.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar, Self

import casadi as ca
import numpy as np
import pandas as pd

from estimators.base import Tags
from estimators.codegen import Layout, ScanFunction, compiled_scan
from estimators.gaussian_step import (
    CHANNELS,
    MAX_STEP_S,
    OUT,
    ROW,
    carry_layout,
    consts_layout,
    full_step,
)
from estimators.kalman_update import gated_adaptive_update, leading_minors
from estimators.model import (
    DEFAULT_VEHICLE,
    N_U,
    N_X,
    N_Y,
    Output,
    SingleTrackModel,
    State,
    single_track,
)
from estimators.noise import FilterNoise, available_noise, load_noise, noise_file
from estimators.params import SingleTrackParams, load_single_track, vehicle_file
from estimators.robust import (
    GUARD_CHANNELS,
    GUARD_START,
    MOTION_CODE,
    GuardLimits,
    Motion,
    record_guard_events,
)
from estimators.scan import ScanEstimator
from estimators.tuning import tune_process_noise
from estimators.validation import Boolean, Interval, Nullable, Tuple

#: Compiled full steps, per filter class and graph parameters.
_SCANS: dict[tuple, ScanFunction] = {}
#: Gate value that accepts everything (a finite stand-in for infinity in the compiled graph).
NO_GATE = 1e30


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


class GaussianFilter(ScanEstimator):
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

    required_channels = CHANNELS
    outputs = ("vy", "vx", "yaw_rate", "vy_var")
    tags = Tags(gives_covariance=True, gives_nis=True)
    row_layout = ROW
    out_layout = OUT
    _kind: ClassVar[str] = ""
    #: The shipped tuning the filter starts from when told none (default: its own ``_kind``).
    _noise_kind: ClassVar[str | None] = None
    #: The step takes the estimated vx as an extra input after :class:`Input` (linear KF).
    _schedules_on_vx: ClassVar[bool] = False
    #: The road friction is a state (:mod:`estimators.friction`; :func:`full_step`'s
    #: ``friction``).
    _friction: ClassVar[bool] = False
    _parameter_constraints = {
        "vehicle": vehicle_file(),
        "mu_nominal": Interval(0, 1.5, closed="right"),
        "noise": Nullable(noise_file()),
        # Spectral densities may be 0 (a state without process noise), never negative.
        # Bounded so that a slip of units is refused, not run: the shipped tunings are 1e-6..1,
        # a vehicle does not accelerate its states by more than 100 (SI units)^2/s of noise.
        "process_noise": Nullable(Tuple(N_X, Interval(0, 100, closed="both"))),
        # 0 would make the innovation covariance singular when a channel is missing.
        "measurement_std": Nullable(Tuple(N_Y, Interval(0, 50, closed="right"))),
        # vx [m/s], vy [m/s], yaw rate [rad/s]: beyond 100 is no longer a prior.
        "initial_std": Tuple(3, Interval(0, 100, closed="right")),
        # Walking pace to 36 km/h: above it the slip angles would be wrong while driving.
        "low_speed_m_s": Interval(0, 10, closed="right"),
        # A car moving sideways at 100 m/s (360 km/h) is no longer a car.
        "max_abs_vy_m_s": Interval(0, 100, closed="right"),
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
        kind = self._noise_kind or self._kind
        return cached_load(load_noise, kind if kind in _shipped_noise() else "default")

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
        self.ratio_ = params.steering_ratio
        self.limits_ = GuardLimits.for_vehicle(params)
        self.adapt_tau_s_ = noise.adapt_time_constant_s
        key = (type(self), self._graph_key())
        if key not in _SCANS:
            model = self.model_of(params)
            step = self.build_step(model)
            _SCANS[key] = compiled_scan(full_step(
                step, self.limits_, step.size1_in(2), self._schedules_on_vx,
                f"{self._kind}_full", friction=self._friction,
                utilisation=model.utilisation if self._friction else None))
        self.scan_key_ = key
        self.carry_layout_ = carry_layout(self._n_u(), self._friction)
        super()._reset()

    def model_of(self, params: SingleTrackParams) -> SingleTrackModel:
        """The single-track model the filter runs on (road friction ``mu_nominal``)."""
        return single_track(params, self.mu_nominal, self.low_speed_m_s)

    def _n_u(self) -> int:
        """Inputs of the filter's step (the linear KF adds its scheduling speed)."""
        return N_U + int(self._schedules_on_vx)

    def carry_layout(self) -> Layout:
        return self.carry_layout_

    def _scan(self) -> ScanFunction:
        return _SCANS[self.scan_key_]

    def _start(self) -> tuple[np.ndarray, np.ndarray]:
        noise = self.resolved_noise()
        q = noise.process_noise if self.process_noise is None else self.process_noise
        std = noise.measurement_std if self.measurement_std is None else self.measurement_std
        r_var = np.asarray(std, float) ** 2
        lo, hi = (np.asarray(b, float) ** 2 for b in noise.std_bounds)
        n_x = N_X + int(self._friction)
        p0 = np.zeros(n_x)
        p0[[State.VX, State.VY, State.YAW_RATE]] = np.asarray(self.initial_std, float) ** 2
        p0[State.YAW_RATE_BIAS] = noise.initial_yaw_rate_bias_std_rad_s**2
        p0[State.AY_BIAS] = noise.initial_ay_bias_std_m_s2**2
        extra = self._extra_consts(p0) if self._friction else {}
        q = np.concatenate([np.asarray(q, float), extra.pop("q_extra", [])])
        consts = consts_layout(self._friction).values({
            "q": q, **extra,
            # An explicit prior outside the file's bounds widens them: the prior is always
            # allowed.
            "r_lo": np.minimum(lo, r_var), "r_hi": np.maximum(hi, r_var),
            "gate2": noise.gate_sigma**2, "p0": np.diag(p0), "ratio": self.ratio_,
            "tau": self.adapt_tau_s_, "max_abs_vy": self.max_abs_vy_m_s,
            "adaptive": float(bool(self.adaptive))})
        lay = self.carry_layout()
        zeros = {name: np.zeros(s.stop - s.start) for name, s in lay.slices.items()}
        # At rest the readings are idle vibration, not the noise met while driving: a noise
        # estimate of its own (rest_r_var), used only for the offsets learnt at rest.
        carry = lay.values({**zeros, **GUARD_START, "P": np.diag(p0), "r_var": r_var,
                            "rest_r_var": r_var})
        return carry, consts

    def _extra_consts(self, p0: np.ndarray) -> dict[str, Any]:
        """The friction filter's constants (:data:`estimators.gaussian_step.FRICTION_CONSTS`)
        and its ``q_extra``; fills its initial variance into ``p0``."""
        raise NotImplementedError

    def _record(self, t: float, z: np.ndarray, out: np.ndarray) -> None:
        raw = {ch: float(z[CHANNELS.index(ch)]) for ch in GUARD_CHANNELS}
        lay = self.out_layout
        record_guard_events(self.limits_, self.events_, self.rejected_, t, raw, out, lay)
        meas = (CHANNELS.index("yaw_rate"), CHANNELS.index("ay"), CHANNELS.index("vx"))
        rej, first = out[lay["gate_rejected"]], out[lay["gate_first"]]
        for ch in range(N_Y):
            if rej[ch] > 0:
                name = Output(ch).name.lower()
                self.rejected_[name] += 1
                if first[ch] > 0:
                    self.events_.append((t, f"{name} gated: innovation beyond the gate (value "
                                            f"{float(z[meas[ch]]):.4g})"))
        if out[lay.index("reinit")] > 0:
            vy = float(out[lay.index("reinit_vy")])
            minors = [float(v) for v in out[lay["minors"]]]
            self.events_.append((t, f"re-initialised: vy={vy!r}, minors={minors!r}"))
        if self._friction:
            if out[lay.index("held_first")] > 0:
                self.events_.append((t, f"vy held to the kinematic envelope (update gave "
                                        f"{float(out[lay.index('held_vy')]):.4g} m/s)"))
            if out[lay.index("spin_first")] > 0:
                self.events_.append((t, "spin: the sideslip estimate stays at the kinematic "
                                        "envelope (the car is sliding beyond what the model "
                                        "follows)"))

    def _substeps(self, t: np.ndarray, z: np.ndarray, dt: np.ndarray
                  ) -> tuple[np.ndarray, None]:
        # A gap in the time stamps: prediction-only sub-steps of at most MAX_STEP_S.
        return np.maximum(1, np.ceil(dt / MAX_STEP_S - 1e-9)).astype(np.int64), None

    # --- the carried state, by name ---------------------------------------------------------
    def _carried_float(self, name: str) -> float:
        return float(self.carry_[self.carry_layout().index(name)])

    @property
    def x_(self) -> np.ndarray:
        """Current state estimate (see :class:`estimators.model.State`)."""
        return self.carried("x")

    @property
    def P_(self) -> np.ndarray:
        """Current covariance, shape (n, n) (n = 5, or 6 with the friction state)."""
        n = N_X + int(self._friction)
        return self.carried("P").reshape(n, n, order="F")

    @property
    def r_std_(self) -> np.ndarray:
        return np.sqrt(self.carried("r_var"))

    @property
    def innovation_(self) -> np.ndarray:
        return self.carried("innovation")

    @property
    def motion_(self) -> Motion:
        code = self._carried_float("motion")
        return next(m for m, c in MOTION_CODE.items() if c == code)

    @property
    def nis_(self) -> float:
        return self._carried_float("nis")

    @property
    def nis_dof_(self) -> int:
        return int(self._carried_float("nis_dof"))

    @property
    def nis_sum_(self) -> float:
        return self._carried_float("nis_sum")

    @property
    def nis_dof_sum_(self) -> int:
        return int(self._carried_float("nis_dof_sum"))

    @property
    def nll_(self) -> float:
        return self._carried_float("nll")

    @property
    def started_(self) -> bool:
        return self._carried_float("started") > 0

    @property
    def resting_(self) -> bool:
        return self._carried_float("resting") > 0
