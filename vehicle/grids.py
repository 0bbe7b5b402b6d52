"""Scenario grids: the reference training (J-turn) and test (DLC) grids, and small ones.

Seeds: run ``i`` of a grid gets ``base_seed + i``, so a grid is reproducible from one number.
"""

from __future__ import annotations

from vehicle.config import ConfigError
from vehicle.manoeuvres import Scenario

#: Reference training grid (reference 3.4.1): J-turn hold angles, speeds, friction values.
TRAIN_ANGLES_DEG = (40.0, 60.0, 90.0, 100.0, 120.0)
TRAIN_SPEEDS_KMH = tuple(float(v) for v in range(20, 121, 10))
TRAIN_MU = (0.3, 0.5, 0.85, 1.0)
#: Reference test grid (reference 4): DLC speeds and friction values.
TEST_SPEEDS_KMH = (30.0, 50.0, 70.0)
TEST_MU = (0.3, 0.5, 0.85, 1.0)
JTURN_RATE_DEG_S = 400.0


def jturn_grid(
    angles_deg=TRAIN_ANGLES_DEG, speeds_kmh=TRAIN_SPEEDS_KMH, mus=TRAIN_MU,
    directions=("left", "right"), base_seed: int = 1000,
) -> list[Scenario]:
    """J-turns over every combination (angle, speed, mu, direction)."""
    out = []
    for a in angles_deg:
        for v in speeds_kmh:
            for m in mus:
                for d in directions:
                    out.append(Scenario(manoeuvre="jturn", speed_kmh=v, mu=m, direction=d,
                                        steering_wheel_angle_deg=a,
                                        steering_rate_deg_s=JTURN_RATE_DEG_S,
                                        seed=base_seed + len(out)))
    return out


def dlc_scenario(speed_kmh: float = 50.0, mu: float = 1.0, seed: int = 0,
                 direction: str = "left_right") -> Scenario:
    """One reference test record: a left ISO 3888-1 DLC followed by a right one."""
    return Scenario(manoeuvre="dlc", speed_kmh=speed_kmh, mu=mu, direction=direction, seed=seed)


def dlc_grid(speeds_kmh=TEST_SPEEDS_KMH, mus=TEST_MU, base_seed: int = 2000) -> list[Scenario]:
    """DLC records over every (mu, speed) cell."""
    out = []
    for m in mus:
        for v in speeds_kmh:
            out.append(dlc_scenario(v, m, seed=base_seed + len(out)))
    return out


GRIDS = {
    "train": lambda: jturn_grid(),
    "test": lambda: dlc_grid(),
    "train-small": lambda: jturn_grid(angles_deg=(60.0, 120.0), speeds_kmh=(40.0, 80.0),
                                      mus=(0.3, 1.0)),
    "test-small": lambda: dlc_grid(speeds_kmh=(50.0,), mus=(0.5, 1.0)),
    # Two 4-second J-turns: for smoke tests of the tool chain, not for results.
    "smoke": lambda: [
        Scenario(manoeuvre="jturn", speed_kmh=60.0, mu=m, steering_wheel_angle_deg=60.0,
                 steering_rate_deg_s=JTURN_RATE_DEG_S, duration_s=4.0, seed=3000 + i)
        for i, m in enumerate((0.5, 1.0))
    ],
}


def grid(name: str) -> list[Scenario]:
    """A named grid: ``train`` (440 J-turns), ``test`` (12 DLC cells), or a small one
    (``train-small``, ``test-small``, ``smoke``)."""
    try:
        return GRIDS[name]()
    except KeyError:
        raise ConfigError(f"grid {name!r} unknown; known grids: {', '.join(GRIDS)}") from None
