"""Cost of one vehicle.tyre.tyre_forces call at the truth plant's batch size.

The plant calls it once per 1 ms step on arrays of shape (440, 4) (the J-turn grid of DESIGN.md,
four wheels). Prints the median and the best of many calls in microseconds, next to the cost of
one numpy arctan on the same array (a yardstick for the machine), and the time that 12 s of
simulation at 1 kHz would spend in the tyre model.

Run: ``python benchmarks/bench_tyre.py [--runs 440] [--calls 2000]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vehicle.params import load_vehicle
from vehicle.tyre import tyre_forces


def _time_calls(fn, calls: int) -> np.ndarray:
    out = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=440)
    ap.add_argument("--calls", type=int, default=2000)
    args = ap.parse_args()

    p = load_vehicle().tyre
    rng = np.random.default_rng(0)
    shape = (args.runs, 4)
    # A realistic mix: mostly small slips, some wheels near or past the peak.
    kappa = rng.normal(0.0, 0.05, shape)
    alpha = rng.normal(0.0, 0.06, shape)
    fz = rng.uniform(1500.0, 6500.0, shape)
    mu = np.repeat(rng.choice([0.3, 0.5, 0.85, 1.0], (args.runs, 1)), 4, axis=1)
    side = np.array([-1.0, 1.0, -1.0, 1.0])  # fl, fr, rl, rr

    def call():
        tyre_forces(kappa, alpha, fz, mu, p, side)

    for _ in range(50):  # warm-up: caches, allocator
        call()
    t = _time_calls(call, args.calls)
    ref = _time_calls(lambda: np.arctan(kappa), args.calls)

    med = float(np.median(t))
    print(f"tyre_forces on {shape}: median {med:.1f} us, best {t.min():.1f} us "
          f"per call ({args.calls} calls)")
    print(f"  yardstick: one np.arctan on the same array, median {np.median(ref):.1f} us")
    print(f"  12 s at 1 kHz: {12_000 * med * 1e-6:.2f} s in the tyre model")


if __name__ == "__main__":
    main()
