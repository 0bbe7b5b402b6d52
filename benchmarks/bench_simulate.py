"""Benchmark: generate the full reference training grid (440 J-turns, 12 s each).

Prints wall time, simulated-to-wall ratio and peak memory (this process plus its workers).
Run: ``python benchmarks/bench_simulate.py [--workers N] [--grid train] [--vehicle NAME]``
(``--vehicle sports_rwd``: a car with a tyre per axle, two tyre-law calls per step).
"""

from __future__ import annotations

import argparse
import resource
import time

from vehicle.grids import grid
from vehicle.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", default="train")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--vehicle", default="sedan_d", help="preset name or TOML file")
    args = ap.parse_args()
    scenarios = grid(args.grid)
    simulated = sum(s.record_duration_s for s in scenarios)
    t0 = time.perf_counter()
    ds = simulate(scenarios, vehicle=args.vehicle, workers=args.workers)
    wall = time.perf_counter() - t0
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"grid {args.grid}, vehicle {args.vehicle}: {len(scenarios)} runs, "
          f"{simulated:.0f} s simulated, "
          f"{len(ds.samples)} samples")
    print(f"wall time {wall:.1f} s, simulated/wall {simulated / wall:.0f}x")
    print(f"peak RSS: main {own:.0f} MiB, largest worker {kids:.0f} MiB")


if __name__ == "__main__":
    main()
