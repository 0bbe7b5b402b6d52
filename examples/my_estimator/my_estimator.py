"""A leaky kinematic integrator: a complete example estimator (README, "Writing an estimator")."""

import math

from estimators import Estimator, Tags
from estimators.validation import Interval


class LeakyIntegrator(Estimator):
    """``dvy/dt = ay - r vx - vy / time_constant_s``: the kinematic law with a leak to 0.

    Parameters
    ----------
    time_constant_s : float
        Leak time constant [s], > 0. A constant ay offset b settles at vy = b tau instead of
        drifting without bound.
    """

    required_channels = ("ay", "yaw_rate", "vx")
    outputs = ("vy",)
    tags = Tags()
    _parameter_constraints = {"time_constant_s": Interval(0, None, closed="neither")}

    def __init__(self, time_constant_s: float = 2.0) -> None:
        self.time_constant_s = time_constant_s  # store only; reset() validates

    def _reset(self) -> None:
        self.vy_ = 0.0
        self.held_ = [0.0, 0.0, 0.0]  # last valid ay [m/s^2], yaw rate [rad/s], vx [m/s]

    def _step(self, t: float, dt: float, z: tuple[float, ...]) -> tuple[float, ...]:
        ay, r, vx = self.held_
        # Exact solution over dt with the inputs held: stable for any dt.
        decay = math.exp(-dt / self.time_constant_s)
        self.vy_ = self.vy_ * decay + (ay - r * vx) * self.time_constant_s * (1.0 - decay)
        # A missing reading (NaN) holds the last valid one.
        self.held_ = [h if math.isnan(v) else v for h, v in zip(self.held_, z, strict=True)]
        return (self.vy_,)
