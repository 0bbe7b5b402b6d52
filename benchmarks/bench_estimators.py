"""Per-step latency of each registered estimator on a 200 Hz stream, against naive baselines.

Run: ``python benchmarks/bench_estimators.py [seconds]``. The baselines, measured in the same
run, are filterpy's ExtendedKalmanFilter / UnscentedKalmanFilter with the CasADi model called
naively per step (one call each for f, F, h, H; one per sigma point).
"""

from __future__ import annotations

import sys
import time

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

import estimators
from estimators.model import N_X, State, single_track
from estimators.noise import load_noise
from estimators.testing import synthetic_stream


def naive(kind: str, stream) -> float:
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


def main(seconds: float = 5.0) -> None:
    stream = synthetic_stream(duration_s=seconds)
    rows = [("naive filterpy EKF (baseline)", naive("ekf", stream)),
            ("naive filterpy UKF (baseline)", naive("ukf", stream))]
    for name in estimators.available():
        est = estimators.make(name)
        est.run(stream.iloc[:10])  # build and compile outside the timing
        best = np.inf
        for _ in range(3):
            start = time.perf_counter()
            est.run(stream)
            best = min(best, (time.perf_counter() - start) / len(stream) * 1e6)
        rows.append((name, best))
    base = rows[0][1]
    print(f"{'estimator':32s} {'us/step':>9s} {'vs naive EKF':>13s}")
    for name, us in rows:
        print(f"{name:32s} {us:9.1f} {us / base:12.2f}x")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 5.0)
