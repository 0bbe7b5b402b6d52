"""Observers on the linear lateral single-track model, gain-scheduled on vx.

States (vy, yaw_rate), input road-wheel angle, measurements (yaw_rate, ay). The linear model is
the Jacobian of the shared CasADi model (:meth:`estimators.model.SingleTrackModel.
lateral_linearisation`) at straight running, tabulated on a speed grid, so it is safe at low
speed for the same reason the model is (the speed floor in the slip angles). Between grid
points every matrix is interpolated linearly; speeds are taken as ``|vx|`` and clipped to the
grid. Integration is forward Euler with sub-steps short enough for the fastest closed-loop pole.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from estimators.base import Estimator, Tags
from estimators.model import single_track
from estimators.validation import Interval, PathLike

#: Speed grid of the schedule [m/s].
SPEED_GRID_M_S = np.arange(0.0, 70.0 + 1e-9, 0.5)
#: Euler sub-step bound: dt x |fastest closed-loop pole| stays below this.
EULER_MARGIN = 0.5


@lru_cache(maxsize=16)
def gain_schedule(vehicle: str, mu_nominal: float, low_speed_m_s: float,
                  pole_factor: float) -> np.ndarray:
    """Rows ``[A(4), B(2), C(4), D(2), L(4), pole_max]`` per grid speed (matrices row-major).

    ``L`` places the poles of ``A - L C`` at ``pole_factor`` times the open-loop poles of
    ``A`` (python-control's ``place``); ``pole_max`` is the largest closed-loop |pole| [1/s].
    """
    import control

    model = single_track(vehicle, mu_nominal, low_speed_m_s)
    rows = []
    for v in SPEED_GRID_M_S:
        a, b, c, d = model.lateral_linearisation(float(v))
        poles = pole_factor * np.linalg.eigvals(a)
        gain = np.asarray(control.place(a.T, c.T, poles)).T
        rows.append(np.concatenate([a.ravel(), b.ravel(), c.ravel(), d.ravel(), gain.ravel(),
                                    [np.max(np.abs(poles))]]))
    return np.asarray(rows)


class ScheduledObserver(Estimator):
    """Shared machinery of the Luenberger and sliding-mode observers.

    Parameters
    ----------
    vehicle : str
        Vehicle preset name or TOML path.
    mu_nominal : float
        Road friction the model assumes [1].
    pole_factor : float
        Observer poles = this x the model's open-loop poles at the current speed (> 1: faster).
    low_speed_m_s : float
        Speed floor of the model's slip angles [m/s].
    """

    required_channels = ("steering_wheel_angle", "yaw_rate", "ay", "vx")
    outputs = ("vy", "yaw_rate")
    tags = Tags()
    _parameter_constraints = {
        "vehicle": PathLike(),
        "mu_nominal": Interval(0, 1.5, closed="right"),
        "pole_factor": Interval(0, None, closed="neither"),
        "low_speed_m_s": Interval(0, None, closed="neither"),
    }

    def __init__(self, vehicle: str = "sedan_d", mu_nominal: float = 1.0,
                 pole_factor: float = 2.0, low_speed_m_s: float = 1.0) -> None:
        self.vehicle = vehicle
        self.mu_nominal = mu_nominal
        self.pole_factor = pole_factor
        self.low_speed_m_s = low_speed_m_s

    def _reset(self) -> None:
        self.table_ = gain_schedule(str(self.vehicle), float(self.mu_nominal),
                                    float(self.low_speed_m_s), float(self.pole_factor))
        self.dv_ = float(SPEED_GRID_M_S[1] - SPEED_GRID_M_S[0])
        self.ratio_ = single_track(self.vehicle, self.mu_nominal, self.low_speed_m_s
                                   ).params.steering_ratio
        self.vy_ = 0.0
        self.r_ = math.nan  # set from the first yaw-rate reading
        self.held_ = [0.0, 0.0]  # road-wheel angle [rad], |vx| [m/s]

    def matrices_at(self, vx: float) -> list[float]:
        """The interpolated schedule row at speed ``|vx|`` [m/s], as floats."""
        s = min(abs(vx) / self.dv_, len(self.table_) - 1.000001)
        i = int(s)
        lo = self.table_[i]
        return (lo + (s - i) * (self.table_[i + 1] - lo)).tolist()

    def correction(self, e_r: float, e_ay: float) -> tuple[float, float]:
        """Output-error signal fed through ``L`` (identity for the Luenberger observer)."""
        return e_r, e_ay

    def _step(self, t: float, dt: float, z: tuple[float, ...]) -> tuple[float, ...]:
        swa, r_meas, ay_meas, vx = z
        delta, speed = self.held_
        if self.r_ != self.r_:  # first yaw-rate reading starts the state
            if r_meas == r_meas:
                self.r_ = r_meas
            else:
                return (self.vy_, 0.0)
        if dt > 0:
            (a11, a12, a21, a22, b1, b2, c11, c12, c21, c22, d1, d2,
             l11, l12, l21, l22, pmax) = self.matrices_at(speed)
            n_sub = max(1, math.ceil(dt * pmax / EULER_MARGIN))
            h = dt / n_sub
            vy, r = self.vy_, self.r_
            for _ in range(n_sub):
                # Innovations of missing channels are 0: predict only.
                e_r = r_meas - (c11 * vy + c12 * r + d1 * delta) if r_meas == r_meas else 0.0
                e_a = ay_meas - (c21 * vy + c22 * r + d2 * delta) if ay_meas == ay_meas else 0.0
                g_r, g_a = self.correction(e_r, e_a)
                dvy = a11 * vy + a12 * r + b1 * delta + l11 * g_r + l12 * g_a
                dr = a21 * vy + a22 * r + b2 * delta + l21 * g_r + l22 * g_a
                vy, r = vy + h * dvy, r + h * dr
            self.vy_, self.r_ = vy, r
        # Inputs for the next interval (zero-order hold); missing ones keep their last value.
        if swa == swa:
            self.held_[0] = swa / self.ratio_
        if vx == vx:
            self.held_[1] = abs(vx)
        return (self.vy_, self.r_)
