"""Scores of one estimate against the truth: accuracy, consistency, compute cost.

Accuracy (reference eqs. 9 and 10, with ``m`` samples)::

    RMSE = sqrt(1/m sum (vy - vy_hat)^2)        MAE = 1/m sum |vy - vy_hat|

plus the maximum absolute error, the RMSE of the sideslip angle in degrees and the normalised
RMSE (RMSE / RMS of the true vy), which compares cells of very different excitation.

Consistency (estimators that give ``vy_var``): the normalised estimation error squared of vy,
``NEES_k = e_k^2 / var_k`` (1 degree of freedom), and, where the estimator exposes it, the
normalised innovation squared ``NIS_k`` with ``dof_k`` measured channels. A consistent filter has
``E[NEES] = 1`` and ``E[NIS_k] = dof_k``. The bounds given are the two-sided chi-square
interval of the time-averaged value assuming independent samples (Bar-Shalom et al.,
*Estimation with Applications to Tracking and Navigation*, 5.4); successive samples of one
record are correlated, so they are optimistic (narrow): read them together with the fraction of
samples above the per-sample 95 % chi-square point, which should be near 5 %.

At the limit of adhesion (issue 18):

* road friction: an estimator that outputs ``mu`` (and optionally ``mu_var``) is scored
  against the truth's ``mu`` on the samples where the tyres are highly utilised
  (:func:`tyre_utilisation` > :data:`HIGH_UTILISATION`), the only ones where friction is
  observable: ``mu_rmse_high_util``, ``mu_nees_high_util``, ``n_high_util``;
* physically unreasonable estimates: the campaign's kinematic envelope
  (:func:`unreasonable_fraction`), for every study;
* spins: ``true_spin`` (the truth's |sideslip| from the direction of travel exceeds
  :data:`SPIN_SIDESLIP_DEG` on a scored sample) and ``spin_events`` (the estimator's
  ``events_`` entries that mention "spin").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

#: Confidence of the consistency bounds.
CONFIDENCE = 0.95


@dataclass(frozen=True)
class MetricInfo:
    """How a metric is named, shown and ranked.

    Parameters
    ----------
    name : str
        Column value in ``metrics.csv``.
    unit : str
        Display unit.
    label : str
        Heading in the report.
    lower_is_better : bool
        The best estimator of a cell has the lowest value (False: not ranked).
    fmt : str
        Format of a value in the report's tables.
    """

    name: str
    unit: str
    label: str
    lower_is_better: bool = True
    fmt: str = "{:.4f}"

    def format(self, value: float) -> str:
        return "n/a" if not np.isfinite(value) else self.fmt.format(value)


#: Every metric of the tidy table, in report order.
METRICS: tuple[MetricInfo, ...] = (
    MetricInfo("rmse_vy", "m/s", "RMSE of vy (eq. 9)"),
    MetricInfo("mae_vy", "m/s", "MAE of vy (eq. 10)"),
    MetricInfo("max_abs_error_vy", "m/s", "maximum absolute error of vy"),
    MetricInfo("rmse_sideslip_deg", "deg", "RMSE of the sideslip angle"),
    MetricInfo("nrmse_vy", "1", "normalised RMSE of vy (RMSE / RMS of true vy)"),
    MetricInfo("us_per_step", "µs", "compute cost per step", fmt="{:.1f}"),
    MetricInfo("nees_mean", "1", "mean NEES of vy (consistent: 1)", False, "{:.3g}"),
    MetricInfo("nees_bound_lo", "1", "lower 95 % bound of mean NEES", False, "{:.3g}"),
    MetricInfo("nees_bound_hi", "1", "upper 95 % bound of mean NEES", False, "{:.3g}"),
    MetricInfo("nees_frac_above", "1", "fraction of samples with NEES above chi2(1) 95 %",
               False, "{:.3f}"),
    MetricInfo("nis_mean", "1", "mean NIS (consistent: mean dof)", False, "{:.3g}"),
    MetricInfo("nis_dof_mean", "1", "mean NIS degrees of freedom", False, "{:.3g}"),
    MetricInfo("nis_bound_lo", "1", "lower 95 % bound of mean NIS", False, "{:.3g}"),
    MetricInfo("nis_bound_hi", "1", "upper 95 % bound of mean NIS", False, "{:.3g}"),
    MetricInfo("nis_frac_above", "1", "fraction of samples with NIS above chi2(dof) 95 %",
               False, "{:.3f}"),
    MetricInfo("n_samples", "1", "samples scored", False, "{:.0f}"),
    MetricInfo("max_abs_vy_below_gate", "m/s", "largest |vy| estimated below the speed gate",
               False),
    MetricInfo("unreasonable_fraction", "1", "share of samples outside the kinematic envelope",
               fmt="{:.4f}"),
    MetricInfo("unreasonable_samples", "1", "samples outside the kinematic envelope", fmt="{:.0f}"),
    MetricInfo("mu_rmse_high_util", "1", "RMSE of μ̂ where the tyre utilisation > 0.7"),
    MetricInfo("mu_nees_high_util", "1", "mean NEES of μ̂ where the tyre utilisation > 0.7",
               False, "{:.3g}"),
    MetricInfo("n_high_util", "1", "scored samples with tyre utilisation > 0.7", False,
               "{:.0f}"),
    MetricInfo("true_spin", "1", "the truth spins (|sideslip| > 30 deg): 1, else 0", False,
               "{:.0f}"),
    MetricInfo("spin_events", "1", "estimator events that flag a spin", False, "{:.0f}"),
)
METRIC_INFO: dict[str, MetricInfo] = {m.name: m for m in METRICS}


#: The envelope of physically reasonable lateral velocity (see :func:`unreasonable_fraction`).
ENVELOPE_FLOOR_M_S = 0.5
ENVELOPE_MAX_SIDESLIP_RAD = math.radians(20.0)
#: Tyre utilisation above which mu-hat is scored [1] (see :func:`tyre_utilisation`).
HIGH_UTILISATION = 0.7
#: A sideslip from the direction of travel beyond this is a spin [deg].
SPIN_SIDESLIP_DEG = 30.0
#: Gravity [m/s^2] of the utilisation.
GRAVITY_M_S2 = 9.81


def _pair(truth: np.ndarray, estimate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(truth, dtype=float)
    e = np.asarray(estimate, dtype=float)
    if t.shape != e.shape or t.ndim != 1 or t.size == 0:
        raise ValueError(f"expected two non-empty 1-D arrays of one length, got {t.shape} and "
                         f"{e.shape}")
    return t, e


def rmse(truth: np.ndarray, estimate: np.ndarray) -> float:
    """Root-mean-square error (reference eq. 9), in the unit of the inputs."""
    t, e = _pair(truth, estimate)
    return float(np.sqrt(np.mean((t - e) ** 2)))


def mae(truth: np.ndarray, estimate: np.ndarray) -> float:
    """Mean absolute error (reference eq. 10), in the unit of the inputs."""
    t, e = _pair(truth, estimate)
    return float(np.mean(np.abs(t - e)))


def max_abs_error(truth: np.ndarray, estimate: np.ndarray) -> float:
    """Largest absolute error, in the unit of the inputs."""
    t, e = _pair(truth, estimate)
    return float(np.max(np.abs(t - e)))


def nrmse(truth: np.ndarray, estimate: np.ndarray) -> float:
    """RMSE divided by the RMS of the truth [1]; inf for an all-zero truth with an error."""
    t, e = _pair(truth, estimate)
    rms = float(np.sqrt(np.mean(t**2)))
    err = rmse(t, e)
    if rms == 0.0:
        return 0.0 if err == 0.0 else float("inf")
    return err / rms


def sideslip_rmse_deg(true_sideslip_rad: np.ndarray, vy: np.ndarray, vx: np.ndarray) -> float:
    """RMSE [deg] of the sideslip ``atan2(vy_hat, vx_hat)`` against the true sideslip [rad].

    Parameters
    ----------
    true_sideslip_rad : ndarray
        True body sideslip angle [rad].
    vy, vx : ndarray
        Estimated lateral velocity and the longitudinal speed used with it [m/s].

    Notes
    -----
    The error is the angle difference wrapped to [-180, 180) deg: reversing puts the sideslip
    near +-180 deg, where an estimate just across the seam is a small error, not ~360 deg.
    """
    t, e = _pair(true_sideslip_rad, np.arctan2(np.asarray(vy, float), np.asarray(vx, float)))
    diff = np.mod(t - e + np.pi, 2.0 * np.pi) - np.pi
    return float(np.degrees(np.sqrt(np.mean(diff**2))))


def chi2_mean_bounds(n: int, total_dof: float, confidence: float = CONFIDENCE
                     ) -> tuple[float, float]:
    """Two-sided interval of the mean of ``n`` independent chi-square terms.

    The sum of ``n`` independent chi-square terms with ``total_dof`` degrees of freedom in all
    is chi-square(``total_dof``); the mean's interval is that one's divided by ``n``.
    """
    if n <= 0 or total_dof <= 0:
        return (float("nan"), float("nan"))
    a = 1.0 - confidence
    return (float(chi2.ppf(a / 2, total_dof) / n), float(chi2.ppf(1 - a / 2, total_dof) / n))


def nees_summary(truth: np.ndarray, estimate: np.ndarray, variance: np.ndarray,
                 confidence: float = CONFIDENCE) -> dict[str, float]:
    """Mean NEES of a scalar estimate, its bounds and the fraction above the 95 % point.

    Parameters
    ----------
    truth, estimate : ndarray
        True and estimated values [m/s].
    variance : ndarray
        The estimator's variance of the estimate [m^2/s^2], > 0.
    """
    t, e = _pair(truth, estimate)
    var = np.asarray(variance, dtype=float)
    if var.shape != t.shape:
        raise ValueError(f"variance: expected shape {t.shape}, got {var.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        nees = (t - e) ** 2 / var
    lo, hi = chi2_mean_bounds(t.size, float(t.size), confidence)
    return {"nees_mean": float(np.mean(nees)), "nees_bound_lo": lo, "nees_bound_hi": hi,
            "nees_frac_above": float(np.mean(nees > chi2.ppf(confidence, 1)))}


def nis_summary(nis: np.ndarray, dof: np.ndarray, confidence: float = CONFIDENCE
                ) -> dict[str, float]:
    """Mean NIS, its bounds and the fraction above the per-sample 95 % point.

    Samples with no measured channel (``dof == 0``, NIS 0 by definition) are left out.

    Parameters
    ----------
    nis : ndarray
        Normalised innovation squared per sample [1].
    dof : ndarray
        Number of measured channels per sample [1].
    """
    v = np.asarray(nis, dtype=float)
    d = np.asarray(dof, dtype=float)
    keep = d > 0
    v, d = v[keep], d[keep]
    if v.size == 0:
        nan = float("nan")
        return {"nis_mean": nan, "nis_dof_mean": nan, "nis_bound_lo": nan, "nis_bound_hi": nan,
                "nis_frac_above": nan}
    lo, hi = chi2_mean_bounds(v.size, float(d.sum()), confidence)
    return {"nis_mean": float(np.mean(v)), "nis_dof_mean": float(np.mean(d)),
            "nis_bound_lo": lo, "nis_bound_hi": hi,
            "nis_frac_above": float(np.mean(v > _chi2_points(confidence, d)))}


def _chi2_points(confidence: float, dof: np.ndarray) -> np.ndarray:
    """``chi2.ppf(confidence, dof)`` per sample, computed once per distinct dof (a record has
    a handful among thousands of samples; the quantile costs far more than the look-up)."""
    values, inverse = np.unique(dof, return_inverse=True)
    return np.asarray(chi2.ppf(confidence, values), dtype=float)[inverse.reshape(dof.shape)]


def score(t: np.ndarray, true_vy: np.ndarray, true_sideslip: np.ndarray, vy: np.ndarray,
          vx: np.ndarray, *, vy_var: np.ndarray | None = None, nis: np.ndarray | None = None,
          nis_dof: np.ndarray | None = None, exclude_s: float = 0.0,
          speed_m_s: np.ndarray | None = None, min_speed_m_s: float = 0.0,
          mu_hat: np.ndarray | None = None, mu_var: np.ndarray | None = None,
          true_mu: np.ndarray | None = None, utilisation: np.ndarray | None = None,
          envelope: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
          events: Sequence[tuple[float, str]] | None = None) -> dict[str, float]:
    """Every accuracy and consistency metric of one estimate over one record.

    Parameters
    ----------
    t : ndarray
        Time stamps [s] (the record starts at ``t[0]``).
    true_vy, true_sideslip : ndarray
        Truth: lateral velocity [m/s] and sideslip [rad].
    vy, vx : ndarray
        The estimate of vy and the longitudinal speed to pair it with [m/s].
    vy_var, nis, nis_dof : ndarray, optional
        The estimator's variance of vy [m^2/s^2], NIS and NIS degrees of freedom.
    exclude_s : float
        Warm-up: samples with ``t - t[0] < exclude_s`` are left out [s].
    speed_m_s : ndarray, optional
        Reference speed of every sample [m/s] (true vx where known); with ``min_speed_m_s``.
    min_speed_m_s : float
        Speed gate: samples with ``|speed_m_s| < min_speed_m_s`` are not scored [m/s]; the
        largest |vy| estimated on them is ``max_abs_vy_below_gate`` (NaN if there is none).
    mu_hat, mu_var : ndarray, optional
        The estimator's road friction and its variance [1]; scored (:func:`mu_summary`) on
        the scored samples where ``utilisation`` > :data:`HIGH_UTILISATION`, with
        ``true_mu`` and ``utilisation`` [1].
    envelope : (vx, ay, yaw_rate), optional
        Measured speed [m/s], lateral acceleration [m/s^2] and yaw rate [rad/s] of every
        sample: ``unreasonable_fraction`` and ``unreasonable_samples`` of the whole record
        (:func:`unreasonable_mask`; no warm-up or gate, as the campaign report's).
    events : sequence of (t, message), optional
        The estimator's ``events_``: ``spin_events`` counts those whose message mentions
        "spin".

    Returns
    -------
    dict
        Metric name (see :data:`METRICS`) -> value.
    """
    t = np.asarray(t, dtype=float)
    keep = (t - t[0]) >= exclude_s - 1e-9
    if not keep.any():
        raise ValueError(f"warm-up of {exclude_s} s leaves no sample of a {t[-1] - t[0]:.2f} s "
                         "record")
    below_max = float("nan")
    if speed_m_s is not None and min_speed_m_s > 0:
        speed = np.abs(np.asarray(speed_m_s, dtype=float))
        # NaN speed (a dropout) is not known to be moving: gated like standstill.
        slow = keep & ~(speed >= min_speed_m_s)
        if slow.any():
            below_max = float(np.max(np.abs(np.asarray(vy, float)[slow])))
        keep = keep & ~slow
        if not keep.any():
            raise ValueError(f"speed gate of {min_speed_m_s * 3.6:g} km/h leaves no sample of "
                             f"a {t[-1] - t[0]:.2f} s record (the car never moves faster)")
    tv, ev = np.asarray(true_vy, float)[keep], np.asarray(vy, float)[keep]
    out = {"rmse_vy": rmse(tv, ev), "mae_vy": mae(tv, ev), "max_abs_error_vy":
           max_abs_error(tv, ev), "nrmse_vy": nrmse(tv, ev),
           "rmse_sideslip_deg": sideslip_rmse_deg(np.asarray(true_sideslip, float)[keep], ev,
                                                  np.asarray(vx, float)[keep]),
           "n_samples": float(keep.sum()), "max_abs_vy_below_gate": below_max}
    if vy_var is not None:
        out.update(nees_summary(tv, ev, np.asarray(vy_var, float)[keep]))
    if nis is not None and nis_dof is not None:
        out.update(nis_summary(np.asarray(nis, float)[keep], np.asarray(nis_dof, float)[keep]))
    beta = travel_sideslip_deg(np.asarray(true_sideslip, float)[keep])
    if np.isfinite(beta).any():
        out["true_spin"] = float(np.nanmax(beta) > SPIN_SIDESLIP_DEG)
    if mu_hat is not None and true_mu is not None and utilisation is not None:
        out.update(mu_summary(np.asarray(true_mu, float)[keep], np.asarray(mu_hat, float)[keep],
                              None if mu_var is None else np.asarray(mu_var, float)[keep],
                              np.asarray(utilisation, float)[keep]))
    if envelope is not None:
        dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
        bad = unreasonable_mask(vy, *envelope, dt)
        out["unreasonable_fraction"] = float(np.mean(bad))
        out["unreasonable_samples"] = float(bad.sum())
    if events is not None:
        out["spin_events"] = float(sum("spin" in str(msg).lower() for _, msg in events))
    return out


def unreasonable_mask(vy: np.ndarray, vx: np.ndarray, ay: np.ndarray, yaw_rate: np.ndarray,
                      dt: float) -> np.ndarray:
    """Samples whose estimated vy no car could have, given the measured motion (True: out).

    Two bounds, both from the sensor channels the estimator saw, either violated counts:

    * geometric: ``|vy| <= 0.5 m/s + tan(20 deg) |vx|`` (a sideslip beyond 20 deg is a spin,
      not driving; the floor covers parking manoeuvres);
    * kinematic: vy changes only through ``dvy/dt = ay - r vx``; over the record,
      ``|vy(t)| <= 0.5 m/s + int_0^t |ay - r vx| dt'`` (measured channels, NaN as 0).

    A non-finite vy is out. On a record where the car truly spins, a correct estimate beyond
    20 deg counts as out too: read it with ``true_spin``.

    Parameters
    ----------
    vy : ndarray
        Estimated lateral velocity [m/s].
    vx, ay, yaw_rate : ndarray
        Measured speed [m/s], lateral acceleration [m/s^2], yaw rate [rad/s].
    dt : float
        Sample interval [s].
    """
    vy = np.asarray(vy, dtype=float)
    vx = np.asarray(vx, dtype=float)
    excite = np.nan_to_num(np.abs(np.asarray(ay, float) - np.asarray(yaw_rate, float) * vx),
                           nan=0.0)
    budget = ENVELOPE_FLOOR_M_S + np.cumsum(excite) * dt
    geometric = ENVELOPE_FLOOR_M_S + math.tan(ENVELOPE_MAX_SIDESLIP_RAD) * np.nan_to_num(
        np.abs(vx), nan=0.0)
    with np.errstate(invalid="ignore"):
        return (np.abs(vy) > np.minimum(budget, geometric)) | ~np.isfinite(vy)


def unreasonable_fraction(vy: np.ndarray, vx: np.ndarray, ay: np.ndarray, yaw_rate: np.ndarray,
                          dt: float) -> float:
    """Fraction [1] of samples outside the envelope of :func:`unreasonable_mask` (same
    parameters); 0 for an empty record."""
    bad = unreasonable_mask(vy, vx, ay, yaw_rate, dt)
    return float(np.mean(bad)) if bad.size else 0.0


def _segment_gradient(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """dx/dt per segment of increasing ``t`` (a table of several records restarts its clock:
    no difference is taken across a restart)."""
    out = np.full(x.shape, np.nan)
    cuts = np.flatnonzero(np.diff(t) <= 0) + 1
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, t.size], strict=True):
        if b - a >= 2:
            out[a:b] = np.gradient(x[a:b], t[a:b])
    return out


def tyre_utilisation(t: np.ndarray, true_vx: np.ndarray, true_vy: np.ndarray,
                     true_yaw_rate: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Mean tyre utilisation of the car [1]: horizontal acceleration over what friction allows.

    ``u = sqrt(ax^2 + ay^2) / (mu g)`` with the body-frame acceleration of the CoG from the
    truth's velocities, ``ax = dvx/dt - r vy``, ``ay = dvy/dt + r vx`` (central differences
    in time). On a flat road the tyres' horizontal forces sum to ``m a`` (less aerodynamic
    drag and rolling resistance, a few per cent), so ``u`` is the friction share the axles use
    on average: 1 when every tyre is at its peak; a single tyre's utilisation is higher with
    load transfer. Bank and grade add a gravity component the tyres carry, left out here.

    Parameters
    ----------
    t : ndarray
        Time [s].
    true_vx, true_vy : ndarray
        True body-frame velocities of the CoG [m/s].
    true_yaw_rate : ndarray
        True yaw rate [rad/s].
    mu : ndarray
        True road friction under the car [1] (the truth's ``mu`` channel).

    Returns
    -------
    ndarray
        Utilisation per sample [1]; NaN where ``mu`` is not positive or an input is missing.
    """
    t = np.asarray(t, dtype=float)
    vx, vy = np.asarray(true_vx, float), np.asarray(true_vy, float)
    r = np.asarray(true_yaw_rate, float)
    mu = np.asarray(mu, float)
    ax = _segment_gradient(vx, t) - r * vy
    ay = _segment_gradient(vy, t) + r * vx
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(mu > 0, np.hypot(ax, ay) / (mu * GRAVITY_M_S2), np.nan)


def travel_sideslip_deg(true_sideslip: np.ndarray) -> np.ndarray:
    """|Sideslip| from the direction of travel [deg], 0..90: reversing (sideslip near
    +-180 deg) is travel along the body axis, not a spin."""
    b = np.abs(np.degrees(np.asarray(true_sideslip, dtype=float)))
    b = np.mod(b, 360.0)
    b = np.minimum(b, 360.0 - b)
    return np.minimum(b, 180.0 - b)


def mu_summary(true_mu: np.ndarray, mu_hat: np.ndarray, mu_var: np.ndarray | None,
               utilisation: np.ndarray) -> dict[str, float]:
    """Scores of a friction estimate on the highly utilised samples.

    Parameters
    ----------
    true_mu, mu_hat : ndarray
        True and estimated road friction [1].
    mu_var : ndarray or None
        The estimator's variance of mu-hat [1].
    utilisation : ndarray
        Tyre utilisation [1] (:func:`tyre_utilisation`); samples above
        :data:`HIGH_UTILISATION` are scored.

    Returns
    -------
    dict
        ``n_high_util``, and where it is > 0 ``mu_rmse_high_util`` and (with ``mu_var``)
        ``mu_nees_high_util``; NaN otherwise.
    """
    m, e = _pair(true_mu, mu_hat)
    util = np.asarray(utilisation, dtype=float)
    high = (util > HIGH_UTILISATION) & np.isfinite(m) & np.isfinite(e)
    out = {"n_high_util": float(high.sum()), "mu_rmse_high_util": float("nan")}
    if mu_var is not None:
        out["mu_nees_high_util"] = float("nan")
    if high.any():
        out["mu_rmse_high_util"] = rmse(m[high], e[high])
        if mu_var is not None:
            var = np.asarray(mu_var, dtype=float)[high]
            with np.errstate(divide="ignore", invalid="ignore"):
                out["mu_nees_high_util"] = float(np.mean((m[high] - e[high]) ** 2 / var))
    return out
