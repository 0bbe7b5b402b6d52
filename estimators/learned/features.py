"""Input features of the learned estimators: channels, derived signals, mirror parity, taps.

A feature row is computed from one sample's channel readings (and, for a hybrid, the physics
estimator's vy at that sample) by :func:`feature_rows`, the one function both the batched
``run`` and the streaming ``step`` use. Features:

- the sensor channels of :attr:`FeatureSpec.channels` (SI units);
- ``vy_rate_kinematic`` = ay - yaw_rate vx [m/s^2], the body-frame kinematic derivative of vy
  (what the open-loop integrator integrates), when the channels hold ay, yaw_rate and vx;
- ``vy_physics`` [m/s], a physics estimator's vy (``FeatureSpec.physics``, e.g. the Luenberger
  observer), the signal a hybrid corrects;
- ``yaw_rate_innovation`` = yaw_rate - the physics estimator's yaw rate [rad/s] (with
  ``FeatureSpec.innovation``): the observer's output error, which says where its linear model
  stops holding.

``FeatureSpec.exclude`` names features that are computed (e.g. channels the physics estimator
needs) but not given to the network.

**Mirror symmetry.** Driving the mirrored manoeuvre (left <-> right) flips the sign of every
lateral quantity (steering, ay, yaw rate, vy) and keeps the longitudinal ones (ax, vx, throttle,
engine speed, gear). :data:`PARITY` records that sign per feature. Odd features are normalized
with mean 0 (scale = RMS), so mirroring a normalized window is multiplying it by the parity
vector, and the estimator builds the symmetry in exactly: vy(mirror x) = -vy(x) and
vy_var(mirror x) = vy_var(x). Wheel speeds would need left/right swapping and are not offered.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimators.lstm.windows import Normalization
from vehicle.channels import BASIC_NAMES

VY_RATE = "vy_rate_kinematic"
VY_PHYSICS = "vy_physics"
R_INNOVATION = "yaw_rate_innovation"
#: Columns of the physics array: the physics estimator's vy [m/s] and yaw rate [rad/s].
PHYSICS_OUTPUTS = ("vy", "yaw_rate")
_DERIVED = ("vy_rate_kinematic", "vy_physics", "yaw_rate_innovation")
#: Sign of each feature under left/right mirroring (+1 even, -1 odd).
PARITY: dict[str, int] = {
    "steering_wheel_angle": -1, "ay": -1, "yaw_rate": -1,
    "ax": 1, "vx": 1, "throttle": 1, "engine_speed": 1, "gear": 1,
    VY_RATE: -1, VY_PHYSICS: -1, R_INNOVATION: -1,
}
_KINEMATIC_NEEDS = ("ay", "yaw_rate", "vx")


@dataclass(frozen=True)
class FeatureSpec:
    """What a learned estimator sees.

    Parameters
    ----------
    channels : tuple of str
        Sensor channels (SI), from :data:`PARITY`'s channel names; default the five that real
        logs carry (:data:`vehicle.channels.BASIC_NAMES`).
    kinematic : bool
        Add ``vy_rate_kinematic`` (needs ay, yaw_rate, vx in ``channels``).
    physics : str or None
        Registered estimator whose vy becomes the ``vy_physics`` feature and the base the
        network corrects (a hybrid); ``None``: the network estimates vy alone.
    physics_params : mapping
        Keyword arguments of the physics estimator.
    taps : tuple of int
        Delays of the window's time steps [samples at 200 Hz], strictly decreasing (oldest
        first), the last one 0 (the current sample).
    innovation : bool
        Add ``yaw_rate_innovation`` (needs ``physics`` with a yaw-rate output and yaw_rate in
        ``channels``).
    exclude : tuple of str
        Features read or computed but not given to the network.
    """

    channels: tuple[str, ...] = BASIC_NAMES
    kinematic: bool = True
    physics: str | None = None
    physics_params: Mapping[str, Any] = field(default_factory=dict)
    taps: tuple[int, ...] = (80, 40, 20, 10, 5, 2, 0)
    innovation: bool = False
    exclude: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "exclude", tuple(self.exclude))
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "taps", tuple(int(t) for t in self.taps))
        object.__setattr__(self, "physics_params", dict(self.physics_params))
        bad = [c for c in self.channels if c not in PARITY or c in _DERIVED]
        if bad or not self.channels:
            raise ValueError(f"FeatureSpec.channels: {bad or '(none)'} not usable; choose from "
                             f"{[c for c in PARITY if c not in _DERIVED]}")
        if self.innovation and (self.physics is None or "yaw_rate" not in self.channels):
            raise ValueError("FeatureSpec.innovation needs a physics estimator and yaw_rate in "
                             "channels")
        unknown = [c for c in self.exclude if c not in self.all_names]
        if unknown or len(self.names) == 0:
            raise ValueError(f"FeatureSpec.exclude: {unknown or 'every feature'} not "
                             f"excludable; features are {self.all_names}")
        if len(set(self.channels)) != len(self.channels):
            raise ValueError(f"FeatureSpec.channels repeat: {self.channels!r}")
        if self.kinematic and any(c not in self.channels for c in _KINEMATIC_NEEDS):
            raise ValueError(f"FeatureSpec.kinematic needs channels {_KINEMATIC_NEEDS}, got "
                             f"{self.channels!r}")
        taps = np.asarray(self.taps)
        if len(taps) == 0 or taps[-1] != 0 or np.any(np.diff(taps) >= 0) or taps[0] < 0:
            raise ValueError(f"FeatureSpec.taps must be strictly decreasing delays [samples] "
                             f"ending in 0, got {self.taps!r}")

    @property
    def all_names(self) -> tuple[str, ...]:
        """Every feature computed, in column order (before :attr:`exclude`)."""
        return (*self.channels, *((VY_RATE,) if self.kinematic else ()),
                *((VY_PHYSICS,) if self.physics is not None else ()),
                *((R_INNOVATION,) if self.innovation else ()))

    @property
    def names(self) -> tuple[str, ...]:
        """The network's input features, in column order."""
        return tuple(n for n in self.all_names if n not in self.exclude)

    @property
    def parity(self) -> np.ndarray:
        """Mirror sign per feature (+1 / -1)."""
        return np.array([PARITY[n] for n in self.names], dtype=np.float64)

    @property
    def history(self) -> int:
        """Samples a window reaches back (the largest tap)."""
        return self.taps[0]

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {"channels": list(self.channels), "kinematic": self.kinematic,
                "physics": self.physics, "physics_params": dict(self.physics_params),
                "taps": list(self.taps), "innovation": self.innovation,
                "exclude": list(self.exclude)}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> FeatureSpec:
        """Inverse of :meth:`to_json`."""
        return cls(channels=tuple(d["channels"]), kinematic=bool(d["kinematic"]),
                   physics=d.get("physics"), physics_params=dict(d.get("physics_params", {})),
                   taps=tuple(d["taps"]), innovation=bool(d.get("innovation", False)),
                   exclude=tuple(d.get("exclude", ())))


def feature_rows(spec: FeatureSpec, z: np.ndarray, physics: np.ndarray | None) -> np.ndarray:
    """The network's feature rows from channel readings.

    Parameters
    ----------
    spec : FeatureSpec
    z : ndarray, shape (n, len(spec.channels))
        Readings in ``spec.channels`` order [SI].
    physics : ndarray, shape (n, 2), or None
        The physics estimator's vy [m/s] and yaw rate [rad/s] (:data:`PHYSICS_OUTPUTS`),
        required when ``spec.physics`` is set.

    Returns
    -------
    ndarray, shape (n, len(spec.names))
    """
    z = np.asarray(z, dtype=np.float64)
    cols = {c: z[:, i] for i, c in enumerate(spec.channels)}
    if spec.kinematic:
        cols[VY_RATE] = cols["ay"] - cols["yaw_rate"] * cols["vx"]
    if spec.physics is not None:
        if physics is None:
            raise ValueError(f"features need the physics estimate ({spec.physics!r} vy)")
        physics = np.asarray(physics, dtype=np.float64).reshape(len(z), len(PHYSICS_OUTPUTS))
        cols[VY_PHYSICS] = physics[:, 0]
        if spec.innovation:
            cols[R_INNOVATION] = cols["yaw_rate"] - physics[:, 1]
    return np.stack([cols[n] for n in spec.names], axis=1)


def fit_mirror_normalization(x: np.ndarray, names: Sequence[str]) -> Normalization:
    """Per-feature normalization whose odd features (:data:`PARITY`) have mean 0 and scale
    RMS, so that mirroring commutes with normalizing; even features get mean and std."""
    x = np.asarray(x, dtype=np.float64)
    parity = np.array([PARITY[n] for n in names])
    mean = np.where(parity < 0, 0.0, x.mean(axis=0))
    scale = np.where(parity < 0, np.sqrt(np.mean(x ** 2, axis=0)), x.std(axis=0))
    scale = np.where(scale > 1e-12, scale, 1.0)  # a constant feature stays constant
    return Normalization(tuple(names), mean, scale)
