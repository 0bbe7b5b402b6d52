"""Peak memory of the simulator against its data: the costs behind the up-front refusal.

Each measurement runs in a fresh process (``ru_maxrss``: its peak resident memory), simulating
``n`` J-turns with a batch of at most ``max_batch`` runs, in-process (one worker). The peak is
fitted as ``base + a * batch run-seconds + b * dataset run-seconds``: ``a`` and ``b`` are the
memory per simulated second of a batch and of the dataset, which :mod:`vehicle.memory` uses to
refuse a request beyond the machine before any work. The fitted values must not exceed the
constants there (the check would then let through a request that does not fit).

    python benchmarks/bench_memory.py            # writes benchmarks/results/bench_memory.json
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import dataclasses, json, resource, sys
from vehicle.grids import grid
from vehicle.simulate import simulate
n, max_batch = int(sys.argv[1]), int(sys.argv[2])
base = [s for s in grid("train") if s.manoeuvre == "jturn"][0]
runs = [dataclasses.replace(base, seed=i) for i in range(n)]
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
ds = simulate(runs, workers=1, max_batch=max_batch)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"n": n, "max_batch": max_batch, "duration_s": base.record_duration_s,
                  "import_peak_bytes": before, "peak_bytes": peak,
                  "samples_bytes": int(ds.samples.memory_usage(deep=True).sum())}))
"""


def measure(n: int, max_batch: int) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(n), str(max_batch)], cwd=ROOT,
                         capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/bench_memory.json"))
    args = ap.parse_args(argv)
    from vehicle.memory import BATCH_BYTES_PER_RUN_S, DATASET_BYTES_PER_RUN_S

    # Batch and dataset sizes varied apart: the same dataset in small and large batches.
    plan = [(16, 16), (64, 16), (64, 64), (128, 16), (128, 128)]
    rows = [measure(n, b) for n, b in plan]
    dur = rows[0]["duration_s"]
    x = np.array([[1.0, min(r["n"], r["max_batch"]) * dur, r["n"] * dur] for r in rows])
    y = np.array([r["peak_bytes"] for r in rows], dtype=float)
    (base, a, b), *_ = np.linalg.lstsq(x, y, rcond=None)
    result = {
        "command": "python benchmarks/bench_memory.py",
        "machine": f"{platform.machine()}, {platform.python_version()}",
        "runs": rows,
        "fit": {"base_bytes": base, "batch_bytes_per_run_s": a, "dataset_bytes_per_run_s": b,
                "max_residual_bytes": float(np.max(np.abs(x @ [base, a, b] - y)))},
        "constants": {"BATCH_BYTES_PER_RUN_S": BATCH_BYTES_PER_RUN_S,
                      "DATASET_BYTES_PER_RUN_S": DATASET_BYTES_PER_RUN_S},
        "constants_cover_the_fit": bool(a <= BATCH_BYTES_PER_RUN_S
                                        and b <= DATASET_BYTES_PER_RUN_S),
    }
    for r in rows:
        print(f"n {r['n']:4d}, batch {r['max_batch']:4d}: peak {r['peak_bytes'] / 2**20:7.1f} MiB "
              f"(after imports {r['import_peak_bytes'] / 2**20:.1f}), samples "
              f"{r['samples_bytes'] / 2**20:.1f} MiB")
    print(f"fit: base {base / 2**20:.1f} MiB, batch {a / 1e6:.3f} MB and dataset {b / 1e6:.3f} "
          f"MB per run-second; constants {BATCH_BYTES_PER_RUN_S / 1e6:.3f} / "
          f"{DATASET_BYTES_PER_RUN_S / 1e6:.3f}: cover the fit: "
          f"{result['constants_cover_the_fit']}")
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0 if result["constants_cover_the_fit"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
