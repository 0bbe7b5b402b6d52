"""Session-wide fixtures: simulations shared by several test modules (simulating is the cost)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def reference_dlc():
    """The reference test records at 30, 50 and 70 km/h on mu = 1.0 (left DLC then right DLC).

    Returns the :class:`vehicle.simulate.Dataset`; runs 0, 1, 2 are 30, 50, 70 km/h.
    """
    from vehicle.grids import dlc_scenario
    from vehicle.simulate import simulate

    return simulate([dlc_scenario(v, 1.0, seed=0) for v in (30.0, 50.0, 70.0)], workers=2)
