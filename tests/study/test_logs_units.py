"""The unit table: every declared unit converts to its SI unit by the right factor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from study.logs.units import UNITS, UnitError, check_convertible, to_si, unit, units_for

# (unit, value in that unit, SI value, SI unit): each from the unit's definition.
CASES = [
    ("deg", 180.0, math.pi, "rad"),
    ("rad", 1.5, 1.5, "rad"),
    ("deg/s", 90.0, math.pi / 2, "rad/s"),
    ("rad/s", 0.3, 0.3, "rad/s"),
    ("km/h", 36.0, 10.0, "m/s"),
    ("m/s", 12.5, 12.5, "m/s"),
    ("g", 1.0, 9.80665, "m/s^2"),
    ("m/s^2", 4.0, 4.0, "m/s^2"),
    ("rpm", 60.0, 2 * math.pi, "rad/s"),
    ("%", 50.0, 0.5, "1"),
    ("1", 0.7, 0.7, "1"),
    ("s", 2.0, 2.0, "s"),
    ("ms", 1500.0, 1.5, "s"),
]


def test_table_is_exactly_the_documented_units():
    assert set(UNITS) == {c[0] for c in CASES}


@pytest.mark.parametrize(("name", "value", "si_value", "si"), CASES)
def test_each_unit_converts_to_si(name, value, si_value, si):
    assert unit(name).si == si
    assert to_si(np.array([value, -value]), name) == pytest.approx([si_value, -si_value],
                                                                    rel=1e-12)
    assert check_convertible(name, si).name == name


def test_unknown_unit_lists_the_known_ones():
    with pytest.raises(UnitError, match="unknown unit 'm/s2'") as exc:
        unit("m/s2")
    for known in UNITS:
        assert known in str(exc.value)


def test_unit_of_another_quantity_names_the_fitting_units():
    with pytest.raises(UnitError, match="'km/h' does not convert to 'rad/s'") as exc:
        check_convertible("km/h", "rad/s")
    assert "deg/s" in str(exc.value) and "rpm" in str(exc.value)
    assert set(units_for("rad")) == {"rad", "deg"}
