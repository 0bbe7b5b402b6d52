"""Benchmark of the learned window estimators (issue 11): streaming latency and throughput.

Usage::

    python benchmarks/bench_learned.py                       # shipped checkpoints, 20 s stream
    python benchmarks/bench_learned.py --seconds 5 --repeats 3 --checkpoints hybrid

What is measured (on the machine it runs on; say which when quoting), on a synthetic 200 Hz
stream of the five portable channels (:func:`estimators.testing.synthetic_stream`):

- **streaming** [us/sample]: ``step`` per sample through the :class:`~estimators.base.Estimator`
  interface (physics estimator included for a hybrid), and for a hybrid its physics estimator's
  own ``step`` cost, so the network's share is the difference; median of ``--repeats`` passes;
- **batched** [windows/s]: ``run`` over the stream (physics pass included) and the bare NumPy
  network on all windows of the stream at once (mirror pair included).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def _median(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench(name: str, seconds: float, repeats: int) -> dict:
    """Latency and throughput of one checkpoint."""
    import estimators
    from estimators.learned.estimator import WindowNetEstimator, load_model, symmetric_head
    from estimators.testing import synthetic_stream

    est = WindowNetEstimator(name)
    stream = synthetic_stream(seconds)
    cols = ["t", *est.required_channels]
    stream = stream.loc[:, cols]
    rows = stream.to_dict("records")
    n = len(rows)

    def loop(e):
        e.reset()
        for r in rows:
            e.step(r)

    out = {"checkpoint": name, "samples": n}
    out["step_us"] = _median(lambda: loop(est), repeats) / n * 1e6
    model = load_model(name)
    if model.features.physics is not None:
        phys = estimators.make(model.features.physics, **model.features.physics_params)
        out["physics_step_us"] = _median(lambda: loop(phys), repeats) / n * 1e6
    out["run_windows_per_s"] = n / _median(lambda: est.run(stream), repeats)
    rng = np.random.default_rng(0)
    windows = rng.normal(size=(n, len(model.features.taps), len(model.mean)))
    out["network_windows_per_s"] = n / _median(lambda: symmetric_head(model, windows), repeats)
    out["parameters"] = est.parameter_count()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoints", default=None, help="comma list (default: every shipped "
                    "checkpoint present)")
    ap.add_argument("--seconds", type=float, default=20.0, help="stream length [s]")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    from estimators.learned.checkpoint import SHIPPED, paths

    names = (args.checkpoints.split(",") if args.checkpoints else
             [s for s in SHIPPED if paths(s)[0].is_file()])
    print("| checkpoint | parameters | step [us/sample] | physics step [us/sample] | "
          "run [windows/s] | network only [windows/s] |")
    print("|---|---|---|---|---|---|")
    for name in names:
        r = bench(name, args.seconds, args.repeats)
        phys = f"{r['physics_step_us']:.1f}" if "physics_step_us" in r else "-"
        print(f"| {name} | {r['parameters']} | {r['step_us']:.1f} | {phys} | "
              f"{r['run_windows_per_s']:,.0f} | {r['network_windows_per_s']:,.0f} |")


if __name__ == "__main__":
    main()
