"""Identify the single-track model's parameters from records with a lateral-velocity reference.

What a vehicle-dynamics engineer does with test-track data: mass, CoG position, yaw inertia
and steering ratio are measured (weighbridge, inertia rig, steering rig) and given; the axle
cornering stiffnesses and the tyres' peak friction and shape are fitted to records carrying a
reference of lateral velocity (in simulation the truth; on a car an optical sensor or a
dual-antenna GNSS).

From each record (samples with ``|vx| >= min_speed_m_s``, thinned to ``thin`` Hz):

* slip angles from the reference: ``alpha_f = delta - atan2(vy + a r, vx)``,
  ``alpha_r = -atan2(vy - b r, vx)``;
* the lateral acceleration of the CoG ``ay = dvy/dt + r vx`` and the yaw acceleration
  ``dr/dt`` by central differences of the (smoothed) reference;
* the model's axle law ``F_i = D_i sin(C atan(B_i alpha_i))``, ``D_i = mu p Fz_i``,
  ``B_i = K_i / (C D_i)`` with ``mu`` the record's road friction (known on a test track; the
  estimators later assume the nominal one) and ``Fz_i`` the static axle load;
* the residuals of each axle's force against the force and moment balance
  (``m ay = F_f cos(delta) + F_r``, ``Iz dr/dt = a F_f cos(delta) - b F_r``) minimised by
  :func:`scipy.optimize.least_squares` with a soft-L1 loss.

Alternating: the axle stiffnesses ``K_f``, ``K_r`` on the quasi-steady linear range with ``p``,
``C`` held, then ``p`` and ``C`` on the near-steady samples with the stiffnesses held. The yaw
inertia is not fitted: with the model's instantaneous tyres (the car's tyres build force over a
relaxation length) the yaw-moment residual of the transients is smallest for an implausibly
large inertia (a trial fit ran into its bound at 3 m a b), so it is a measured input like the
mass.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from estimators.params import G_M_S2, SingleTrackParams

#: Columns a record must carry: the steering sensor and the lateral-velocity reference.
REQUIRED = ("t", "steering_wheel_angle", "true_vx", "true_vy", "true_yaw_rate")


class IdentificationError(ValueError):
    """The records do not allow the fit (too few samples, missing columns, no excitation)."""


@dataclass(frozen=True)
class IdentificationResult:
    """The identified parameters and how well they fit.

    Attributes
    ----------
    params : SingleTrackParams
        ``base`` with the fitted fields replaced.
    n_samples : int
        Samples used in the fit.
    rms_ay_residual_m_s2 : float
        RMS of ``ay - (F_f cos(delta) + F_r) / m`` [m/s^2].
    rms_yaw_acc_residual_rad_s2 : float
        RMS of the yaw-acceleration residual [rad/s^2].
    """

    params: SingleTrackParams
    n_samples: int
    rms_ay_residual_m_s2: float
    rms_yaw_acc_residual_rad_s2: float


def _smooth_derivative(y: np.ndarray, dt: float, window: int) -> tuple[np.ndarray, np.ndarray]:
    w = min(window, len(y) - (1 - len(y) % 2))
    if w < 5:
        return y, np.gradient(y, dt)
    return savgol_filter(y, w, 3), savgol_filter(y, w, 3, deriv=1, delta=dt)


def _record_arrays(rec: pd.DataFrame, ratio: float, mu: float, min_speed: float, thin_hz: float,
                   window: int) -> dict[str, np.ndarray] | None:
    missing = [c for c in REQUIRED if c not in rec.columns]
    if missing:
        raise IdentificationError(f"record lacks column(s) {missing}; needs {list(REQUIRED)}")
    t = rec["t"].to_numpy(float)
    if len(t) < 10:
        return None
    dt = float(np.median(np.diff(t)))
    vx, dvy_vy = rec["true_vx"].to_numpy(float), rec["true_vy"].to_numpy(float)
    vy, dvy = _smooth_derivative(dvy_vy, dt, window)
    r, dr = _smooth_derivative(rec["true_yaw_rate"].to_numpy(float), dt, window)
    delta = rec["steering_wheel_angle"].to_numpy(float) / ratio
    keep = np.abs(vx) >= min_speed
    step = max(1, int(round(1.0 / (thin_hz * dt))))
    idx = np.flatnonzero(keep)[::step]
    if idx.size == 0:
        return None
    return {"vx": vx[idx], "vy": vy[idx], "r": r[idx], "ay": (dvy + r * vx)[idx],
            "dr": dr[idx], "delta": delta[idx], "mu": np.full(idx.size, mu)}


def identify_single_track(
    records: Iterable[pd.DataFrame],
    base: SingleTrackParams,
    *,
    mu: Sequence[float] | None = None,
    min_speed_m_s: float = 5.0,
    thin_hz: float = 50.0,
    smoothing_window: int = 21,
    linear_fraction: float = 0.3,
    quasi_steady_rad_s2: float = 0.05,
    max_linear_slip_rad: float = 0.04,
) -> IdentificationResult:
    """Fit axle cornering stiffnesses, peak friction and shape to records.

    Parameters
    ----------
    records : iterable of DataFrame
        One table per record with ``t`` [s], ``steering_wheel_angle`` [rad] and the reference
        ``true_vx`` [m/s], ``true_vy`` [m/s], ``true_yaw_rate`` [rad/s].
    base : SingleTrackParams
        Measured quantities (mass, yaw inertia, CoG position, steering ratio) and starting
        values of the fitted ones.
    mu : sequence of float, optional
        Road friction of each record [1] (default 1.0 for all).
    min_speed_m_s : float
        Samples slower than this [m/s] are left out (slip angles are ill-defined at rest).
    thin_hz : float
        Rate the samples are thinned to [Hz] (neighbouring 200 Hz samples add no information).
    smoothing_window : int
        Savitzky-Golay window [samples] for the derivatives.
    linear_fraction : float
        Linear range for the stiffnesses: ``|ay|`` below this fraction of ``mu p g`` [1].
    quasi_steady_rad_s2 : float
        Quasi-steady samples for the stiffnesses: ``|dr/dt|`` below this [rad/s^2].
    max_linear_slip_rad : float
        Linear range: both axles' ``|alpha|`` below this too [rad].

    Returns
    -------
    IdentificationResult
    """
    records = list(records)
    mus = [1.0] * len(records) if mu is None else [float(m) for m in mu]
    if len(mus) != len(records):
        raise IdentificationError(f"mu: expected one value per record ({len(records)}), "
                                  f"got {len(mus)}")
    parts = [_record_arrays(rec, base.steering_ratio, m, min_speed_m_s, thin_hz,
                            smoothing_window) for rec, m in zip(records, mus, strict=True)]
    parts = [p for p in parts if p is not None]
    if not parts:
        raise IdentificationError(f"no sample at |vx| >= {min_speed_m_s} m/s in the records")
    d = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    n = d["vx"].size
    if n < 50 or float(np.max(np.abs(d["ay"]))) < 0.5:
        raise IdentificationError(
            f"records carry too little lateral excitation to identify tyres ({n} samples, "
            f"peak |ay| {float(np.max(np.abs(d['ay']))) if n else 0:.2f} m/s^2; need >= 50 "
            "samples and |ay| >= 0.5 m/s^2)")
    a, b, m = base.cog_to_front_axle_m, base.cog_to_rear_axle_m, base.mass_kg
    fz_f, fz_r = base.static_axle_load_n
    alpha_f = d["delta"] - np.arctan2(d["vy"] + a * d["r"], d["vx"])
    alpha_r = -np.arctan2(d["vy"] - b * d["r"], d["vx"])
    cos_d = np.cos(d["delta"])

    iz = base.yaw_inertia_kgm2
    # Per-axle forces from the force and moment balance, the front one along the wheel's own
    # lateral axis; the measured yaw inertia enters only through dr/dt, small in the samples
    # used. Transients are left out: there the car's tyres lag the model's instantaneous ones
    # (relaxation length), which the fit would otherwise read as a different tyre.
    f_meas = ((b * m * d["ay"] + iz * d["dr"]) / (a + b) / cos_d,
              (a * m * d["ay"] - iz * d["dr"]) / (a + b))
    slip = (alpha_f, alpha_r)
    fz = (fz_f, fz_r)
    steady = np.abs(d["dr"]) < quasi_steady_rad_s2 * 4.0
    # Samples of a spinning or sliding car (large slip angles at small ay) carry no stiffness
    # information: the linear range is small slip as well as small ay.
    small_slip = (np.abs(alpha_f) < max_linear_slip_rad) & (np.abs(alpha_r) < max_linear_slip_rad)
    sane = (np.abs(alpha_f) < 0.35) & (np.abs(alpha_r) < 0.35)  # 20 deg: past any tyre peak
    steady &= sane
    lin = ((np.abs(d["ay"]) < linear_fraction * d["mu"] * base.peak_friction * G_M_S2)
           & (np.abs(d["dr"]) < quasi_steady_rad_s2) & small_slip)
    n_lin = int(lin.sum())
    if n_lin < 20:
        raise IdentificationError(
            f"only {n_lin} quasi-steady samples in the linear range (|ay| < "
            f"{linear_fraction:.0%} of mu g, |dr/dt| < {quasi_steady_rad_s2} rad/s^2); "
            "add mild steady cornering to the records")
    weight = 1.0 / (m * G_M_S2)

    def law(k: float, p: float, c: float, axle: int, sel: np.ndarray) -> np.ndarray:
        dd = d["mu"][sel] * p * fz[axle]
        return dd * np.sin(c * np.arctan(k / (c * dd) * slip[axle][sel]))

    # Alternate, as one does on a skid pad: each axle's stiffness from the linear range
    # (quasi-steady, below 30 % of the friction limit: as ISO 4138) with the curve's current
    # bending, then peak and shape from all near-steady samples with the stiffnesses held.
    # Freeing the stiffnesses in the second fit lets the near-peak samples (where lateral
    # load transfer bends the car's axle curve away from the single-tyre law) pull the rear
    # stiffness 14 % above its slope at zero slip (measured on the training grid).
    k = [float(np.sum(f_meas[i][lin] * slip[i][lin]) / np.sum(slip[i][lin] ** 2))
         for i in (0, 1)]  # secants: the start
    pc = np.array([base.peak_friction, base.tyre_shape])
    lo = np.array([0.2, 1.01])
    hi = np.array([2.0, 1.99])
    for _ in range(4):
        sol = least_squares(
            lambda x: np.concatenate([(law(k[i], *x, i, steady) - f_meas[i][steady]) * weight
                                      for i in (0, 1)]),
            pc, bounds=(lo, hi), x_scale=np.array([0.1, 0.1]), loss="soft_l1", f_scale=0.02)
        pc = sol.x
        for i in (0, 1):
            k[i] = float(least_squares(
                lambda kk, i=i, pc=pc: (law(kk[0], *pc, i, lin) - f_meas[i][lin]) * weight,
                [k[i]], bounds=([1.0], [np.inf]), x_scale=[k[i]]).x[0])
    kf, kr = k
    for name, value, fz_axle in (("front", kf, fz_f), ("rear", kr, fz_r)):
        # A car's axle stiffness is 5-30 x its load per rad (cornering coefficient 0.09-0.5
        # per deg); outside 2-60 x the records cannot have shown the linear range.
        if not 2.0 * fz_axle <= value <= 60.0 * fz_axle:
            raise IdentificationError(
                f"cornering_stiffness_{name}_n_rad: identified {value:.4g} N/rad, "
                f"{value / fz_axle:.3g} x the axle load per rad (expected 2-60 x): the records "
                "lack a clean linear range")
    ff = law(kf, *pc, 0, np.ones(n, bool)) * cos_d
    fr = law(kr, *pc, 1, np.ones(n, bool))
    x = pc
    params = base.with_(
        cornering_stiffness_front_n_rad=kf, cornering_stiffness_rear_n_rad=kr,
        peak_friction=float(x[0]), tyre_shape=float(x[1]))
    return IdentificationResult(
        params=params,
        n_samples=int(n),
        rms_ay_residual_m_s2=float(np.sqrt(np.mean((d["ay"] - (ff + fr) / m) ** 2))),
        rms_yaw_acc_residual_rad_s2=float(
            np.sqrt(np.mean((d["dr"] - (a * ff - b * fr) / iz) ** 2))),
    )
