"""Peak memory of `study run --log` on a long log (1.2 M samples at 200 Hz by default).

Run: ``python benchmarks/bench_log_memory.py [--duration-s 6100] [--estimators ...]
[--workers 1]``. The log is the CarMaker example (30.5 s at 100 Hz) repeated end to end, its
time shifted, to the requested duration (6,100 s: 1.22 M samples after resampling to 200 Hz),
written as Parquet. The run is the real command line in a fresh interpreter; its peak resident
memory (``ru_maxrss`` of that process and of its worker processes, whichever is larger) and
its wall time are printed.

Target (issue 12): peak memory <= 2 GB for 1.2 M samples (the LSTM's share is its chunked
``run``, see ``estimators/lstm``).
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT / "tests/data/carmaker/lc_turning.csv"
MAP = ROOT / "examples/carmaker/map.toml"
VEHICLE = ROOT / "examples/carmaker/vehicle.toml"
TARGET_BYTES = 2 * 1024**3


def long_log(duration_s: float, folder: Path) -> Path:
    """The example log repeated to ``duration_s`` [s], as Parquet; returns its path."""
    raw = pd.read_csv(LOG).iloc[:-1]  # the last row is CarMaker's padding (all zeros)
    period = float(raw["Time"].iloc[-1] - raw["Time"].iloc[0]) + 0.01
    n = int(np.ceil(duration_s / period))
    parts = [raw.assign(Time=raw["Time"] + k * period) for k in range(n)]
    log = pd.concat(parts, ignore_index=True)
    log = log[log["Time"] <= raw["Time"].iloc[0] + duration_s]
    path = folder / "long_log.parquet"
    log.to_parquet(path, index=False)
    return path


def whole_log_map(folder: Path) -> Path:
    """The example map without its segments (one cell: the whole long log)."""
    text = MAP.read_text()
    path = folder / "map.toml"
    path.write_text(text[:text.index("[[segments]]")])
    return path


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=6100.0)
    ap.add_argument("--estimators", default="kinematic,luenberger,ekf,lstm5")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        log = long_log(args.duration_s, folder)
        cmd = [sys.executable, "-c", "from study.cli import app; app()", "run", "--log",
               str(log), "--map", str(whole_log_map(folder)), "--vehicle", str(VEHICLE),
               "--estimators", args.estimators, "--workers", str(args.workers),
               "--out", str(folder / "out"), "-q"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.exit(f"run failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
        # Linux reports ru_maxrss in KiB: the largest of the run and its workers.
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
        n = len(pd.read_parquet(folder / "out" / "estimates.parquet", columns=["t"]))
    estimators = args.estimators.split(",")
    print(f"log {args.duration_s:g} s, {n // len(estimators):,} samples at 200 Hz, "
          f"estimators {args.estimators}, workers {args.workers}: wall {wall:.1f} s, peak "
          f"memory {peak / 1024**3:.2f} GiB (target {TARGET_BYTES / 1024**3:.0f} GiB: "
          f"{'met' if peak <= TARGET_BYTES else 'NOT met'})")


if __name__ == "__main__":
    main()
