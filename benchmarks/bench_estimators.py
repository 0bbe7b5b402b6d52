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
import time

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

import estimators
from estimators.base import Estimator
from estimators.model import N_X, State, single_track
from estimators.noise import load_noise
from estimators.testing import synthetic_stream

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
    args = ap.parse_args()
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
    if args.baselines:
        for kind in ("ekf", "ukf"):
            print(f"naive filterpy {kind.upper()} (baseline): {naive(kind, stream):.1f} us/step")


def _backend(name: str) -> str:
    """Which backend the estimator's compiled step got ("c" or the "casadi" fallback)."""
    est = estimators.make(name).reset()
    return est._scan().backend


if __name__ == "__main__":
    main()
