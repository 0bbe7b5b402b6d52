"""Sliding-mode observer on the linear single-track model, with a boundary layer."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from estimators.model import DEFAULT_VEHICLE
from estimators.observers import ScheduledObserver
from estimators.params import SingleTrackParams
from estimators.validation import Interval, Tuple


class SlidingModeObserver(ScheduledObserver):
    """Luenberger structure plus a switching term, smoothed by a boundary layer.

    ``dx/dt = A x + B delta + L (e + rho * sat(e / phi))`` with ``e = y - C x - D delta``
    (per channel: yaw rate, ay). Design choice: a boundary layer ``sat`` (here ``tanh``, smooth)
    rather than a super-twisting law: inside the layer ``|e| < phi`` the observer is linear, so it
    does not chatter on sensor noise, and outside it the switching gain ``rho`` pulls large
    errors in faster than the linear term, robust to the model error a friction change causes.
    ``phi`` is about 1.5 x the measurement noise (incl. model error) of each channel.

    Parameters
    ----------
    switching_gain : tuple of 2 float
        ``rho`` for (yaw_rate [rad/s], ay [m/s^2]).
    boundary_layer : tuple of 2 float
        ``phi`` for (yaw_rate [rad/s], ay [m/s^2]), > 0.
    vehicle, mu_nominal, pole_factor, low_speed_m_s, bias_pole_1_s
        See :class:`estimators.observers.ScheduledObserver`.
    """

    _parameter_constraints = {
        **ScheduledObserver._parameter_constraints,
        # (yaw rate [rad/s], ay [m/s^2]): beyond 1 rad/s and 50 m/s^2 the term is a switch.
        "switching_gain": Tuple(2, Interval(0, 50, closed="both")),
        # phi divides the error: 0 is a division by zero.
        "boundary_layer": Tuple(2, Interval(0, 50, closed="right")),
    }

    def __init__(self, vehicle: str | Path | SingleTrackParams = DEFAULT_VEHICLE,
                 mu_nominal: float = 1.0, pole_factor: float = 1.5,
                 low_speed_m_s: float = 1.0, bias_pole_1_s: float = 0.2,
                 switching_gain: tuple[float, float] = (0.02, 0.4),
                 boundary_layer: tuple[float, float] = (0.012, 0.4)) -> None:
        super().__init__(vehicle, mu_nominal, pole_factor, low_speed_m_s, bias_pole_1_s)
        self.switching_gain = switching_gain
        self.boundary_layer = boundary_layer

    def switching_terms(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.asarray(self.switching_gain, float), np.asarray(self.boundary_layer, float))
