"""Figures of the CommonRoad cross-check (tests/vehicle/test_commonroad.py), printed as a table.

Runs the test's step steers on our plant (preset ``bmw_320i``) and on CommonRoad's multi-body
model in three forms: as the test compares it (camber terms off), with CommonRoad's published
tyre (camber terms on), and with the roll term added to its slip angles. Optional extra cases
beyond the linear range show how the agreement degrades with lateral acceleration.

Run: ``python benchmarks/crosscheck_commonroad.py [--extra]``
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _load_test_module():
    # The test module holds the one implementation of both runs; import it by path (tests/ is
    # not a package).
    path = HERE.parent / "tests" / "vehicle" / "test_commonroad.py"
    spec = importlib.util.spec_from_file_location("test_commonroad", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--extra", action="store_true",
                    help="also 90 km/h at 0.02 rad and 120 km/h at 0.006 rad")
    args = ap.parse_args()
    tc = _load_test_module()
    if args.extra:
        tc.CASES = tc.CASES + ((90.0, 0.02), (120.0, 0.006))
    from vehicle.params import load_vehicle

    vp = load_vehicle("bmw_320i")
    t0 = time.perf_counter()
    ours = tc.plant_runs.__wrapped__(vp)
    print(f"our plant: {len(tc.CASES)} runs in {time.perf_counter() - t0:.1f} s")
    variants = {
        "camber off (test)": (tc.commonroad_params(), tc.vehicle_dynamics_mb),
        "camber on (stock)": (tc.commonroad_params(camber=True), tc.vehicle_dynamics_mb),
        "camber off + roll kinematics": (tc.commonroad_params(), tc.mb_with_roll_kinematics()),
    }
    for name, (p, dyn) in variants.items():
        if dyn is None:
            print(f"\n{name}: skipped (source differs)")
            continue
        t0 = time.perf_counter()
        theirs = tc._commonroad_runs(ours, p, dyn)
        print(f"\nCommonRoad, {name}: {time.perf_counter() - t0:.1f} s")
        print(f"{'case':>16} {'ay g':>6} {'r CR':>8} {'r ours':>8} {'dr %':>7} {'vy CR':>8} "
              f"{'vy ours':>8} {'dvy':>8} {'rms r %':>8} {'rms vy':>7} {'roll CR':>8} "
              f"{'roll ours':>9}")
        for (kmh, delta), o, c in zip(tc.CASES, ours, theirs, strict=True):
            f = tc.compare(o, c)
            steady = o["t"] >= tc.STEADY_FROM_S
            print(f"{kmh:>7.0f} km/h {delta:5.3f} {f['ay_g']:6.3f} {f['yaw_rate_commonroad']:8.5f} "
                  f"{f['yaw_rate_ours']:8.5f} {100 * f['yaw_rate_rel']:+7.2f} "
                  f"{f['vy_commonroad']:+8.4f} {f['vy_ours']:+8.4f} {f['vy_diff']:+8.4f} "
                  f"{100 * f['rms_yaw_rate_rel']:8.2f} {f['rms_vy']:7.4f} "
                  f"{c['roll'][steady].mean():+8.4f} {o['roll'][steady].mean():+9.4f}")
    # What the load-sensitivity law alone predicts (the steady difference's explanation).
    print("\nbicycle model, our axle stiffness under steady load transfer vs static:")
    from vehicle.params import roll_gradient_rad_per_m_s2
    from vehicle.plant import Plant
    from vehicle.tyre import cornering_stiffness

    plant = Plant(vp)
    m, a, b, L = vp.mass_kg, vp.cog_to_front_axle_m, vp.cog_to_rear_axle_m, vp.wheelbase_m

    def bicycle(v, delta, kf, kr):
        r = delta / (L / v + m * v * (b / (L * kf) - a / (L * kr)))
        return r, b * r - v * m * r * v * a / (L * kr)

    for (kmh, delta), o in zip(tc.CASES, ours, strict=True):
        v = float(o["vx_full"][o["t_full"] >= tc.STEADY_FROM_S].mean())
        k = cornering_stiffness(plant.fz_static, vp.tyre)
        kf0, kr0 = k[:2].sum(), k[2:].sum()
        r0, vy0 = bicycle(v, delta, kf0, kr0)
        r = r0
        for _ in range(30):
            s = plant.steady_state(np.array([v]))
            s.roll_rad = np.array([roll_gradient_rad_per_m_s2(vp) * r * v])
            s.ay_filt_m_s2 = np.array([r * v])
            k = cornering_stiffness(plant.wheel_loads(s)[0], vp.tyre)
            kf, kr = k[:2].sum(), k[2:].sum()
            r, vy = bicycle(v, delta, kf, kr)
        print(f"{kmh:>7.0f} km/h {delta:5.3f}: front {100 * (kf / kf0 - 1):+.2f} %, rear "
              f"{100 * (kr / kr0 - 1):+.2f} % stiffness; yaw rate {100 * (r / r0 - 1):+.2f} %, "
              f"vy {vy - vy0:+.4f} m/s")


if __name__ == "__main__":
    main()
