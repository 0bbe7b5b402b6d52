"""Session-wide fixtures: simulations shared by several test modules (simulating is the cost)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def reference_dlc():
    """The reference test records at 30 and 50 km/h on mu = 1.0 (left DLC then right DLC).

    Returns the :class:`vehicle.simulate.Dataset`; run 0 is 30 km/h, run 1 is 50 km/h.
    """
    from vehicle.grids import dlc_scenario
    from vehicle.simulate import simulate

    return simulate([dlc_scenario(30.0, 1.0, seed=0), dlc_scenario(50.0, 1.0, seed=0)],
                    workers=2)
