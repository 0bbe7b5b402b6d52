"""RMSE of vy on the 30/50/70 km/h DLC (mu 1): clean, with steering glitches, after rest.

Run: ``PYTHONPATH=. python benchmarks/robust_table.py`` (about a minute: simulates the three
records, then runs each estimator three ways). The faults are those of the fault-injection test
(``tests/estimators/faults.py``): five 27,900 deg steering samples; 10 s at rest with an idle
accelerometer (ay offset 0.2 m/s^2, noise 4 m/s^2, vx +-0.013 m/s) in front of the record
(scored on the record only). Estimators not registered in this checkout print as "-".
"""

from __future__ import annotations

import numpy as np

import estimators
from tests.estimators.faults import standstill_noise, steering_glitches

NAMES = ("ekf", "ukf", "luenberger", "sliding_mode", "linear_kf", "kinematic")
SPEEDS_KMH = (30.0, 50.0, 70.0)
CASES = {"clean": lambda s: s, "glitches": steering_glitches, "standstill": standstill_noise}


def main() -> None:
    from vehicle.grids import dlc_scenario
    from vehicle.simulate import simulate

    ds = simulate([dlc_scenario(v, 1.0, seed=0) for v in SPEEDS_KMH], workers=2)
    known = set()
    for name in NAMES:
        try:
            estimators.get_class(name)
            known.add(name)
        except (KeyError, ImportError):  # not in this checkout
            pass
    head = " | ".join(f"{c} {v:.0f}" for c in CASES for v in SPEEDS_KMH)
    print(f"| estimator | {head} |")
    print("|---" * (1 + len(CASES) * len(SPEEDS_KMH)) + "|")
    for name in NAMES:
        cells = []
        for fault in CASES.values():
            for run_id in range(len(SPEEDS_KMH)):
                if name not in known:
                    cells.append("-")
                    continue
                record = ds.stream(run_id)
                out = estimators.make(name).run(fault(record))
                vy = out["vy"].to_numpy()[len(out) - len(record):]
                rmse = float(np.sqrt(np.mean((vy - record["true_vy"].to_numpy()) ** 2)))
                cells.append(f"{rmse:.4f}" if np.isfinite(rmse) else "nan")
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
