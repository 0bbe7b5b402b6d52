"""Roads: a tilted plane (bank and grade) and friction that varies under the car.

A :class:`Road` belongs to a :class:`vehicle.manoeuvres.Scenario`; its defaults are the flat,
uniform road of every earlier dataset (and give the same bits: the plant then takes its flat
path). :class:`RoadBatch` turns the roads of a batch of runs into what the plant needs at each
step: gravity in the road plane's axes and the friction under each wheel.

Geometry. The road is one plane. Its axes ``e1``, ``e2`` are the plant's planar ``x``, ``y``
(the course runs along ``x``); ``grade`` tilts ``e1`` up (positive: uphill along ``+x``) and
``bank`` then turns the plane about ``e1`` (positive: the surface rises towards ``+y``, so a car
heading along ``+x`` leans right side down, like a positive roll). Gravity per unit mass in
those axes is ``(-g sin(grade), -g cos(grade) sin(bank))`` in the plane and
``g cos(grade) cos(bank)`` into it; the plant turns the in-plane part into body axes with the
heading. A car at rest on a bank of 1.75 deg therefore reads ``g sin(1.75 deg) = 0.30 m/s^2``
more lateral acceleration (plus what its body roll adds).

Friction. ``Scenario.mu`` is the friction under the left wheels, and under all four unless
``mu_right`` sets the right wheels' (split friction). ``mu_step_to`` replaces both from a
point on: a wheel is on the new surface once its position along ``x`` reaches
``mu_step_at_m`` (each wheel crosses the line in turn), or from the time ``mu_step_at_s`` on.
The truth channel ``mu`` is the mean over the four wheels.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vehicle.config import ConfigError, check_range, from_mapping, param
from vehicle.params import GRAVITY_M_S2

__all__ = ["FLAT_ROAD", "Road", "RoadBatch", "road_from_mapping"]

#: Wheel order of the plant (FL, FR, RL, RR): which wheels are on the right.
_RIGHT = np.array([False, True, False, True])


@dataclass(frozen=True, kw_only=True)
class Road:
    """The road of one run; the defaults are a flat road of uniform friction."""

    bank_deg: float = param("deg", ge=-15, le=15, default=0.0,
                            doc="cross slope; + rises towards +y (car leans right side down)")
    grade_deg: float = param("deg", ge=-15, le=15, default=0.0, doc="+ uphill along +x")
    mu_right: float | None = param("1", gt=0, le=1.5, default=None,
                                   doc="friction under the right wheels (split friction)")
    mu_step_to: float | None = param("1", gt=0, le=1.5, default=None,
                                     doc="friction after the change, all wheels")
    mu_step_at_m: float | None = param("m", ge=-1e6, le=1e6, default=None,
                                       doc="position along x where the friction changes")
    mu_step_at_s: float | None = param("s", ge=0, le=1e4, default=None,
                                       doc="time at which the friction changes")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is not None:
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise ConfigError(f"road.{f.name}: expected a number, got {v!r}")
                check_range(f"road.{f.name}", float(v), f.metadata)
        has_to = self.mu_step_to is not None
        n_at = (self.mu_step_at_m is not None) + (self.mu_step_at_s is not None)
        if has_to and n_at != 1:
            raise ConfigError("road.mu_step_to: needs exactly one of mu_step_at_m, "
                              f"mu_step_at_s (got {n_at})")
        if not has_to and n_at:
            raise ConfigError("road.mu_step_at_m / mu_step_at_s: give mu_step_to too")

    @property
    def is_flat(self) -> bool:
        return self.bank_deg == 0.0 and self.grade_deg == 0.0

    @property
    def is_uniform(self) -> bool:
        return self.mu_right is None and self.mu_step_to is None

    @property
    def is_default(self) -> bool:
        return self.is_flat and self.is_uniform

    def as_row(self, full: bool = False) -> dict[str, Any]:
        """``road_<field>`` columns for a runs table; none for the default road unless
        ``full`` (unset optional fields are None)."""
        if self.is_default and not full:
            return {}
        return {f"road_{f.name}": getattr(self, f.name) for f in dataclasses.fields(self)}


FLAT_ROAD = Road()


def road_from_mapping(data: Mapping[str, Any] | Road) -> Road:
    """A :class:`Road` from a table (e.g. a study file's ``road``), errors naming the key."""
    if isinstance(data, Road):
        return data
    if not isinstance(data, Mapping):
        raise ConfigError(f"road: expected a table, got {data!r}")
    return from_mapping(Road, data, _path="road")


class RoadBatch:
    """The roads of a batch of runs, evaluated for the plant at each step.

    Parameters
    ----------
    roads : sequence of Road
        One per run.
    mu : array (n,)
        Each run's ``Scenario.mu`` (friction under the left wheels, 1).
    wheel_x_m, wheel_y_m : array (4,)
        Wheel positions in body axes relative to the CoG (m), plant wheel order.
    """

    def __init__(self, roads: Sequence[Road], mu: np.ndarray, wheel_x_m: np.ndarray,
                 wheel_y_m: np.ndarray) -> None:
        self.n = len(roads)
        self.mu = np.asarray(mu, dtype=float)
        self.flat = all(r.is_flat for r in roads)
        self.uniform = all(r.is_uniform for r in roads)
        grade = np.radians([r.grade_deg for r in roads])
        bank = np.radians([r.bank_deg for r in roads])
        g = GRAVITY_M_S2
        #: gravity per unit mass in the road plane's axes e1, e2 and along its normal, m/s^2.
        self.g_plane_x = -g * np.sin(grade)
        self.g_plane_y = -g * np.cos(grade) * np.sin(bank)
        self.g_normal = g * np.cos(grade) * np.cos(bank)
        nan = math.nan
        left = self.mu
        right = np.array([nan if r.mu_right is None else r.mu_right for r in roads])
        self._mu_before = np.where(_RIGHT, np.where(np.isnan(right), left, right)[:, None],
                                   left[:, None])
        self._mu_after = np.array([nan if r.mu_step_to is None else r.mu_step_to
                                   for r in roads])[:, None] * np.ones(4)
        self._at_m = np.array([np.inf if r.mu_step_at_m is None else r.mu_step_at_m
                               for r in roads])
        self._at_s = np.array([np.inf if r.mu_step_at_s is None else r.mu_step_at_s
                               for r in roads])
        self._wx, self._wy = np.asarray(wheel_x_m), np.asarray(wheel_y_m)

    def wheel_mu(self, t: float, x_m: np.ndarray, y_m: np.ndarray, yaw_rad: np.ndarray
                 ) -> np.ndarray:
        """Friction under each wheel (n, 4) at time ``t`` (s) for the CoG at (x, y) (m) and
        heading ``yaw`` (rad)."""
        c, s = np.cos(yaw_rad)[:, None], np.sin(yaw_rad)[:, None]
        xw = x_m[:, None] + self._wx * c - self._wy * s
        after = (xw >= self._at_m[:, None]) | (t >= self._at_s)[:, None]
        return np.where(after, self._mu_after, self._mu_before)
