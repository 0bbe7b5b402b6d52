"""Friction-adaptive EKF: road friction as a state, estimated jointly with the sideslip.

Why. Every other model-based estimator assumes the road's friction (``mu_nominal``). In the
linear tyre range that costs nothing (the axle force is ``K alpha`` whatever the friction),
but towards the limit the assumed peak decides everything: in the reference study's 70 km/h
cells on mu 0.3 / 0.5 the EKF assuming mu = 1 has a normalised RMSE of 0.83 / 0.56, the same
filter told the true mu 0.20 / 0.15.

What. The joint sideslip-and-friction estimators of the literature (an EKF with mu as a
random-walk state: Ray 1997; Best, Gordon and Dixon 2000; Wenzel et al. 2006 as a dual EKF;
Hahn et al. 2002 from the yaw and lateral dynamics) exploit that friction is observable exactly
when the tyres work: the sensitivity of the axle force to its peak, ``dF/dD``, is zero at small
slip and grows towards saturation. This filter is that EKF on the toolkit's one single-track
model (:mod:`estimators.model`) with

* a sixth state :data:`estimators.model.MU`, the road friction relative to the tyres' dry
  peak, scaling both axles' peaks, held within ``mu_bounds`` with its variance capped (a
  random walk that is not observed in the linear range would otherwise grow without bound);
* an axle law that saturates instead of falling past its peak (``law="saturating"``,
  :func:`estimators.model.axle_force`): the Magic Formula's falling branch flips the sign of
  the linearisation past the peak, which sends an EKF the wrong way exactly where it matters;
* process noise scheduled on the tyre utilisation (the measured |ay| over what the estimated
  friction allows): the model error of a single-track model grows towards the limit, and
  friction may change (a wet patch) only where it can be seen;
* the kinematic envelope as a state constraint (|vy| within ``tan(max_sideslip) |vx|`` and the
  integral of |ay - r vx| since the start, plus a margin), imposed by projection; a sideslip
  held at the envelope for ``spin_hold_s`` is flagged as a spin; every intervention is an event.

Everything else (gate, adaptive R, standstill, the plausibility guard, the divergence guard,
the noise prior: the EKF's shipped tuning) is :class:`estimators.gaussian.GaussianFilter`'s,
in the same one compiled step (:func:`estimators.gaussian_step.full_step` with ``friction``).
Outputs add ``mu`` and ``mu_var``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from estimators.base import Tags
from estimators.ekf import EKF
from estimators.gaussian_step import out_layout
from estimators.model import DEFAULT_VEHICLE, MU, SingleTrackModel, single_track
from estimators.noise import FilterNoise
from estimators.params import SingleTrackParams, load_single_track
from estimators.validation import Interval, Tuple


class FrictionEKF(EKF):
    """EKF with the road friction as a state (module docstring).

    Parameters
    ----------
    mu_nominal : float
        Prior mean of the road friction [1] (relative to the tyres' dry peak); the filter
        estimates it from there.
    mu_initial_std : float
        Prior std of the road friction [1].
    mu_bounds : tuple of 2 float
        Range the friction estimate is held in [1].
    mu_process_noise : float
        Random-walk density of the friction [1/s] in the linear range.
    mu_process_util : float
        Growth [1] of the friction's random-walk density at full tyre utilisation:
        ``q_mu (1 + mu_process_util u^2)``.
    utilisation_q_gain : float
        Growth [1] of the process noise of vy and the yaw rate at full utilisation:
        ``q (1 + utilisation_q_gain u^2)``.
    max_sideslip_deg : float
        Largest sideslip the kinematic envelope allows [deg].
    envelope_margin_m_s : float
        Margin of the envelope [m/s] (sensor noise, a slow start).
    spin_hold_s : float
        Time [s] the sideslip estimate must stay at the envelope to flag a spin.
    mu_learn_utilisation : tuple of 2 float
        Tyre utilisation [1] (linear force demand over the available peak) at which the
        friction starts to be learnt, and from which it is learnt fully (a partial update in
        between; below the first nothing is learnt: the force hardly depends on friction).
    utilisation_mu_ref : float
        The utilisation is taken at the friction estimate or at this friction [1] if it is
        lower, so that a friction estimate too high (a dry-road start on ice) cannot hide
        that the tyres work.
    vehicle, noise, process_noise, measurement_std, initial_std, low_speed_m_s,
    max_abs_vy_m_s, adaptive
        See :class:`estimators.gaussian.GaussianFilter` (``process_noise`` holds the five
        states of the plain model; the friction's is ``mu_process_noise``).

    Attributes
    ----------
    mu_ : float
        Current friction estimate [1].
    """

    outputs = ("vy", "vx", "yaw_rate", "vy_var", "mu", "mu_var")
    tags = Tags(gives_covariance=True, gives_nis=True)
    out_layout = out_layout(friction=True)
    _kind = "ekf_mu"
    _noise_kind = "ekf"
    _friction = True
    _parameter_constraints = {
        **EKF._parameter_constraints,
        # Relative to the dry peak: ice is about 0.1, dry asphalt 1.
        "mu_nominal": Interval(0.1, 1.3),
        "mu_initial_std": Interval(0.01, 1.0),
        "mu_bounds": Tuple(2, Interval(0.05, 1.5)),
        "mu_process_noise": Interval(0.0, 1.0),
        "mu_process_util": Interval(0.0, 1e4),
        "utilisation_q_gain": Interval(0.0, 1e4),
        # Beyond 60 deg a car is going sideways: no envelope left to impose.
        "max_sideslip_deg": Interval(1.0, 60.0),
        "envelope_margin_m_s": Interval(0.0, 5.0),
        "spin_hold_s": Interval(0.0, 10.0),
        # Utilisation: linear force demand over the peak (the peak itself is at about 3).
        "mu_learn_utilisation": Tuple(2, Interval(0.0, 5.0)),
        "utilisation_mu_ref": Interval(0.05, 1.5),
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
        mu_initial_std: float = 0.3,
        mu_bounds: tuple[float, float] = (0.1, 1.3),
        mu_process_noise: float = 1e-4,
        mu_process_util: float = 300.0,
        utilisation_q_gain: float = 1.0,
        max_sideslip_deg: float = 20.0,
        envelope_margin_m_s: float = 0.4,
        spin_hold_s: float = 0.5,
        mu_learn_utilisation: tuple[float, float] = (0.4, 0.8),
        utilisation_mu_ref: float = 0.6,
    ) -> None:
        super().__init__(vehicle, mu_nominal, noise, process_noise, measurement_std,
                         initial_std, low_speed_m_s, max_abs_vy_m_s, adaptive)
        self.mu_initial_std = mu_initial_std
        self.mu_bounds = mu_bounds
        self.mu_process_noise = mu_process_noise
        self.mu_process_util = mu_process_util
        self.utilisation_q_gain = utilisation_q_gain
        self.max_sideslip_deg = max_sideslip_deg
        self.envelope_margin_m_s = envelope_margin_m_s
        self.spin_hold_s = spin_hold_s
        self.mu_learn_utilisation = mu_learn_utilisation
        self.utilisation_mu_ref = utilisation_mu_ref

    def validate_params(self) -> None:
        super().validate_params()
        lo, hi = self.mu_bounds
        if not self.mu_learn_utilisation[0] < self.mu_learn_utilisation[1]:
            raise ValueError(f"{type(self).__name__}: mu_learn_utilisation must be (start, "
                             f"full) with start < full [1], got {self.mu_learn_utilisation!r}")
        if not lo < hi or not lo <= self.mu_nominal <= hi:
            raise ValueError(f"{type(self).__name__}: mu_bounds must be (low, high) with low < "
                             f"high around mu_nominal [1], got mu_bounds={self.mu_bounds!r}, "
                             f"mu_nominal={self.mu_nominal!r}")

    def _graph_key(self) -> tuple:
        # The friction is a state: the graph does not depend on mu_nominal (its prior mean).
        return (load_single_track(self.vehicle), float(self.low_speed_m_s))

    def model_of(self, params: SingleTrackParams) -> SingleTrackModel:
        return single_track(params, 1.0, self.low_speed_m_s, friction_state=True,
                            law="saturating")

    def _extra_consts(self, p0: np.ndarray) -> dict[str, Any]:
        p0[MU] = float(self.mu_initial_std) ** 2
        x0 = np.zeros(MU + 1)
        x0[MU] = self.mu_nominal
        lo, hi = (float(b) for b in self.mu_bounds)
        return {"q_extra": [float(self.mu_process_noise)], "x0": x0,
                "tan_beta_max": math.tan(math.radians(self.max_sideslip_deg)),
                "envelope_margin": float(self.envelope_margin_m_s), "mu_lo": lo, "mu_hi": hi,
                # The friction's variance never exceeds that of a flat prior over its range.
                "mu_var_hi": (hi - lo) ** 2 / 12.0,
                "q_util_gain": float(self.utilisation_q_gain),
                "q_mu_util": float(self.mu_process_util),
                "learn_lo": float(self.mu_learn_utilisation[0]),
                "learn_hi": float(self.mu_learn_utilisation[1]),
                "util_mu_ref": float(self.utilisation_mu_ref),
                "spin_hold_s": float(self.spin_hold_s)}

    @property
    def mu_(self) -> float:
        return float(self.carried("x")[MU])
