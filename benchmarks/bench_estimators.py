"""Cost of each classical estimator's ``run`` per sample: the compiled batch path against the
per-step path, in the same process on the same 200 Hz stream.

Run: ``python benchmarks/bench_estimators.py [--seconds 20] [--repeats 5] [--baselines]
[--all]``.

``run`` loops the estimator's one compiled step over the record in generated C
(:mod:`estimators.scan`); the per-step path is the loop over ``step`` that streaming uses (the
same compiled step, called once per sample). Both include ``reset`` and the stream's
validation; the best of
``--repeats`` is reported. Issue 10's target: EKF ``run`` <= 2 us per sample. ``--baselines``
adds filterpy's ExtendedKalmanFilter / UnscentedKalmanFilter with the CasADi model called
naively per step (one call each for f, F, h, H; one per sigma point).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

import estimators
from estimators.base import Estimator
from estimators.model import N_X, State, single_track
from estimators.noise import load_noise
from estimators.testing import synthetic_stream

#: Where benchmarks write what they measured (committed: README figures cite these files).
RESULTS = Path(__file__).parent / "results"
#: The classical estimators of issue 10, and the linear KF.
CLASSICAL = ("kinematic", "luenberger", "sliding_mode", "ekf", "ekf_mu", "ukf", "linear_kf")


def naive(kind: str, stream) -> float:
    """us per step of a filterpy filter calling the CasADi model naively (a baseline)."""
    model = single_track()
    noise = load_noise()
    q = np.diag(noise.process_noise)
    r = np.diag(np.square(noise.measurement_std))
    swa, ax = stream["steering_wheel_angle"].to_numpy(), stream["ax"].to_numpy()
    z = stream[["yaw_rate", "ay", "vx"]].to_numpy()
    t = stream["t"].to_numpy()
    u = {"prev": np.zeros(2), "now": np.zeros(2)}

    def fx(x, dt):
        return np.asarray(model.discrete(x, u["prev"], dt)).ravel()

    def hx(x):
        return np.asarray(model.h(x, u["now"])).ravel()

    def hjac(x):
        return np.asarray(model.h_jac(x, u["now"])[1])

    if kind == "ekf":
        f = ExtendedKalmanFilter(N_X, 3)
    else:
        f = UnscentedKalmanFilter(N_X, 3, 0.005, hx, fx,
                                  MerweScaledSigmaPoints(N_X, 1.0, 2.0, 0.0))
    x0 = np.zeros(N_X)
    x0[State.VX], x0[State.YAW_RATE] = z[0, 2], z[0, 0]
    f.x, f.P, f.R = x0, np.diag([1.0, 1.0, 0.01, 1e-4, 0.09]), r
    start = time.perf_counter()
    for k in range(1, len(t)):
        dt = t[k] - t[k - 1]
        u["prev"], u["now"] = u["now"], np.array([swa[k] / 16.0, ax[k]])
        if kind == "ekf":
            f.F = np.asarray(model.discrete_jac(f.x, u["prev"], dt)[1])
            f.Q = q * dt
            f.predict()
            f.x = fx(f.x, dt)
            f.update(z[k], hjac, hx)
            f.x = np.asarray(f.x).ravel()
        else:
            f.Q = q * dt
            f.predict(dt=dt)
            f.update(z[k])
    return (time.perf_counter() - start) / (len(t) - 1) * 1e6


def best_us_per_sample(fn, n: int, repeats: int) -> float:
    """Best wall time of ``fn()`` over ``repeats`` calls, in us per sample of ``n``."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="stream length [s] at 200 Hz")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baselines", action="store_true",
                    help="also time naive filterpy EKF/UKF loops")
    ap.add_argument("--all", action="store_true",
                    help="every registered estimator, not only the classical ones")
    ap.add_argument("--out", type=Path, default=RESULTS / "bench_estimators.json",
                    help="where the measured figures are written (JSON)")
    args = ap.parse_args()
    load_before = os.getloadavg()[0]
    rows = []
    stream = synthetic_stream(duration_s=args.seconds, seed=0)
    n = len(stream)
    print(f"{n} samples ({args.seconds:g} s at 200 Hz), best of {args.repeats}")
    print(f"{'estimator':14s} {'run us/sample':>14s} {'per-step us/sample':>19s} "
          f"{'speed-up':>9s} {'backend':>8s}")
    for name in estimators.available() if args.all else CLASSICAL:
        est = estimators.make(name)
        est.run(stream.iloc[:50])  # build and compile outside the timing
        fast = best_us_per_sample(lambda est=est: est.run(stream), n, args.repeats)
        slow = best_us_per_sample(lambda est=est: Estimator.run(est, stream), n,
                                  max(1, args.repeats // 2))
        backend = _backend(name)
        print(f"{name:14s} {fast:14.2f} {slow:19.1f} {slow / fast:8.1f}x {backend:>8s}")
        rows.append({"estimator": name, "run_us_per_sample": round(fast, 3),
                     "per_step_us_per_sample": round(slow, 2), "backend": backend})
    baselines = {}
    if args.baselines:
        for kind in ("ekf", "ukf"):
            baselines[kind] = round(naive(kind, stream), 2)
            print(f"naive filterpy {kind.upper()} (baseline): {baselines[kind]:.1f} us/step")
    write_result(args.out, {
        "benchmark": "bench_estimators", "command": " ".join(sys.argv),
        "samples": n, "repeats": args.repeats, "rows": rows, "naive_filterpy": baselines,
        **machine_info(load_before)})
    print(f"written: {args.out}")


def machine_info(load_before: float) -> dict:
    """Machine, load average (before and after), commit and time of a benchmark run."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                check=True, cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {"machine": {"platform": platform.platform(), "cpu": platform.processor()
                        or platform.machine(), "cpu_count": os.cpu_count(),
                        "python": platform.python_version()},
            "load_average_before": round(load_before, 2),
            "load_average_after": round(os.getloadavg()[0], 2), "commit": commit,
            "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def write_result(path: Path, result: dict) -> None:
    """Write a benchmark's figures as JSON, atomically (a temporary file, then a rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(path)


def _backend(name: str) -> str:
    """Which backend the estimator's compiled step got ("c" or the "casadi" fallback)."""
    est = estimators.make(name).reset()
    return est._scan().backend


if __name__ == "__main__":
    main()
