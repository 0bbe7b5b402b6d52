"""The one table of units a log may declare, and their conversion to the toolkit's SI units.

Every unit is a pure scale factor onto an SI unit of :mod:`vehicle.channels` (no offsets: a
sensor's bias is the channel map's ``offset``, not a unit). A unit not in :data:`UNITS` is an
error that lists the known ones, so a typo never passes as "no conversion".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Standard gravity [m/s^2], the definition of the unit g (ISO 80000-3). The plant's
#: ``GRAVITY_M_S2`` (9.81) is a physical constant of the model; a logger's "g" is this one.
STANDARD_GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class Unit:
    """A declared unit: the SI unit it converts to and the factor to get there.

    Parameters
    ----------
    name : str
        The unit as written in channel maps.
    si : str
        SI unit of the data contract ("1" for dimensionless).
    scale : float
        SI value = ``scale`` x value in this unit.
    """

    name: str
    si: str
    scale: float


UNITS: dict[str, Unit] = {
    u.name: u
    for u in (
        Unit("rad", "rad", 1.0),
        Unit("deg", "rad", math.pi / 180.0),
        Unit("rad/s", "rad/s", 1.0),
        Unit("deg/s", "rad/s", math.pi / 180.0),
        Unit("rpm", "rad/s", 2.0 * math.pi / 60.0),
        Unit("m/s", "m/s", 1.0),
        Unit("km/h", "m/s", 1.0 / 3.6),
        Unit("m/s^2", "m/s^2", 1.0),
        Unit("g", "m/s^2", STANDARD_GRAVITY_M_S2),
        Unit("1", "1", 1.0),
        Unit("%", "1", 0.01),
        Unit("s", "s", 1.0),
        Unit("ms", "s", 1.0e-3),
    )
}


class UnitError(ValueError):
    """A unit is unknown, or does not convert to the unit a channel needs."""


def unit(name: str) -> Unit:
    """Look a declared unit up.

    Raises
    ------
    UnitError
        If ``name`` is not in :data:`UNITS`; the message lists the known units.
    """
    try:
        return UNITS[name]
    except KeyError:
        raise UnitError(
            f"unknown unit {name!r}; known units: {', '.join(UNITS)}"
        ) from None


def units_for(si: str) -> tuple[str, ...]:
    """The declared units that convert to the SI unit ``si``."""
    return tuple(u.name for u in UNITS.values() if u.si == si)


def check_convertible(name: str, si: str) -> Unit:
    """The unit ``name``, checked to convert to ``si``.

    Raises
    ------
    UnitError
        Unknown unit, or one of another quantity (the message lists the units that fit).
    """
    u = unit(name)
    if u.si != si:
        raise UnitError(
            f"unit {name!r} does not convert to {si!r}; use one of {', '.join(units_for(si))}"
        )
    return u


def to_si(values: np.ndarray, name: str) -> np.ndarray:
    """Values in the declared unit ``name`` converted to its SI unit, float64."""
    return np.asarray(values, dtype=float) * unit(name).scale
