"""Benchmark of vehicle.sensors.measure on the reference study's training-set size.

440 runs x 12 s recorded at 1 kHz (the J-turn grid of DESIGN.md), float32 ideal signals like
the truth plant's, default sensor spec and the sedan_d preset. Prints the wall time (best of
``--repeat`` calls) and the peak memory that one call allocates (tracemalloc, which numpy
reports its buffers to), next to the size of the inputs.

``--sensors faulty`` times the shipped spec with every fault layer (vehicle/faults.py) on top.

Run: ``python benchmarks/bench_sensors.py [--runs 440] [--duration 12] [--repeat 3]
[--sensors default]``
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc

import numpy as np

from vehicle.channels import WHEEL_SPEED_NAMES
from vehicle.params import load_vehicle
from vehicle.sensors import IDEAL_SIGNAL_NAMES, load_sensor_spec, measure


def j_turn_signals(n_runs: int, duration_s: float, dt: float = 1e-3):
    """Plausible ideal signals: speeds 20..120 km/h, a steering step at 1 s, slow braking."""
    t = np.arange(int(round(duration_s / dt)) + 1) * dt
    rng = np.random.default_rng(0)
    vp = load_vehicle()
    u0 = rng.uniform(20, 120, (n_runs, 1)) / 3.6
    u = u0 - 0.3 * t  # gentle deceleration
    swa = np.deg2rad(rng.uniform(40, 120, (n_runs, 1))) * np.clip((t - 1.0) / 0.2, 0, 1)
    delta = swa / vp.steering_ratio
    r = u * delta / (vp.wheelbase_m * (1 + 0.002 * u**2))
    half = 0.5 * vp.track_front_m
    sig = {
        "steering_wheel_angle": swa,
        "throttle": np.full_like(u, 0.1),
        "engine_speed": 150.0 + 2.0 * u,
        "gear": np.clip(np.floor(u / 8.0) + 1, 1, 6),
        "ax": np.full_like(u, -0.3),
        "ay": u * r,
        "yaw_rate": r,
    }
    for name, sign in zip(WHEEL_SPEED_NAMES, (-1, 1, -1, 1), strict=True):
        sig[name] = (u + sign * r * half) / vp.wheel_radius_m
    assert set(sig) == set(IDEAL_SIGNAL_NAMES)
    return {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in sig.items()}, t, vp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=440)
    ap.add_argument("--duration", type=float, default=12.0, help="record length, s")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sensors", default="default", help="sensor spec name or TOML path")
    args = ap.parse_args()

    sig, t, vp = j_turn_signals(args.runs, args.duration)
    spec = load_sensor_spec(args.sensors)
    seeds = list(range(args.runs))
    in_mb = sum(v.nbytes for v in sig.values()) / 2**20

    measure(sig, t, spec, vp, seeds)  # warm-up (imports, page faults)
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        _, ch = measure(sig, t, spec, vp, seeds)
        times.append(time.perf_counter() - t0)
    out_mb = sum(v.nbytes for v in ch.values()) / 2**20
    del ch

    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    _, ch = measure(sig, t, spec, vp, seeds)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    print(f"measure ({spec.name}, {len(spec.faults)} fault layers): {args.runs} runs x "
          f"{args.duration:g} s at {1 / (t[1] - t[0]):g} Hz, {len(sig)} float32 signals "
          f"({in_mb:.0f} MiB in, {out_mb:.0f} MiB out)")
    print(f"wall time: best {min(times):.3f} s, median {float(np.median(times)):.3f} s "
          f"over {args.repeat} calls")
    print(f"peak memory allocated by one call (tracemalloc): {(peak - base) / 2**20:.0f} MiB; "
          f"process max RSS {rss_mb:.0f} MiB")


if __name__ == "__main__":
    main()
