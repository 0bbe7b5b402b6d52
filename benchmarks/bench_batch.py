"""Cost of one plant batch against its size: us per run and 1 ms step, for a campaign-like mix.

A batch holds one car's runs of any manoeuvre, road and perturbation
(:mod:`vehicle.batch_params`); its step costs about the same for one run as for a hundred, so
the cost per run falls with the batch size. This measures ``simulate_batch`` (integration and
recording, no sensors) on the mix a campaign draws: every open-loop manoeuvre and the DLC, a
third of the runs on a 2 deg bank, the nominal car and three perturbed variants in turn
(``--fleet``: the five cars of the campaign fleet, each with its variants, in turn).

Run: ``python benchmarks/bench_batch.py [--sizes 1 32 128 512] [--seconds 4] [--vehicle NAME]
[--fleet]``.
One-off set-up (imports) is paid by a warm-up batch of every kind before the timed ones; each
timed batch still pays its own set-up (the DLC path plan of each variant, the seeded profiles).
"""

from __future__ import annotations

import argparse
import os
import time

from vehicle.manoeuvres import Scenario
from vehicle.params import load_vehicle
from vehicle.perturb import Perturbation, perturb
from vehicle.road import Road
from vehicle.simulate import DEFAULT_DT_S, simulate_batch

KINDS = ("jturn", "sine", "dlc", "launch", "sine_dwell", "slalom", "random_steer",
         "stop_and_go", "brake_in_turn", "reverse")


FLEET = ("sedan_d", "suv", "hatchback", "city_car", "sports_rwd")


def campaign_mix(n: int, seconds: float, vehicles: tuple[str, ...]):
    """``n`` scenarios and their truth vehicles, cycling through kinds, roads and variants."""
    variants = []
    for k in (0, 1, 2, 3):
        for name in vehicles:
            nominal = load_vehicle(name)
            variants.append(nominal if k == 0 else perturb(nominal, Perturbation(
                payload_kg=100.0 * k, payload_x_m=0.2 * k, cornering_stiffness_scale=1 - 0.05 * k,
                friction_scale=1 - 0.04 * k)))
    scenarios = [Scenario(
        manoeuvre=KINDS[i % len(KINDS)],
        speed_kmh=6.0 if KINDS[i % len(KINDS)] == "reverse" else 50.0 + i % 40,
        mu=1.0, steering_wheel_angle_deg=60.0, seed=i, duration_s=seconds,
        road=Road(bank_deg=2.0) if i % 3 == 0 else Road()) for i in range(n)]
    return scenarios, [variants[i % len(variants)] for i in range(n)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 32, 128, 512])
    ap.add_argument("--seconds", type=float, default=4.0, help="record length, s")
    ap.add_argument("--vehicle", default="sedan_d")
    ap.add_argument("--fleet", action="store_true", help="the five campaign cars in turn")
    args = ap.parse_args()
    cars = FLEET if args.fleet else (args.vehicle,)
    steps = round(args.seconds / DEFAULT_DT_S) + 1
    print("load average before (1, 5, 15 min): " + ", ".join(f"{v:.2f}" for v in os.getloadavg()))
    simulate_batch(*campaign_mix(len(KINDS), 2.5, cars))  # imports
    for n in args.sizes:
        scenarios, vehicles = campaign_mix(n, args.seconds, cars)
        t0 = time.perf_counter()
        simulate_batch(scenarios, vehicles)
        wall = time.perf_counter() - t0
        print(f"batch of {n:4d} runs of {args.seconds:g} s: {wall:6.2f} s, "
              f"{wall / steps * 1e6:6.0f} us per step, {wall / steps / n * 1e6:6.2f} us per run "
              f"and step, {wall / n / args.seconds * 20:.3f} s per 20 s record")
    print("load average after: " + ", ".join(f"{v:.2f}" for v in os.getloadavg()))


if __name__ == "__main__":
    main()
