"""Wall time of the default study (`study run`: reference grid, every registered estimator).

Run: ``python benchmarks/bench_study.py [--out DIR] [--workers N]``. Three runs of the real
command line, each in a fresh interpreter (imports included), into one output folder:

* cold: empty cache (simulation, every estimate, report);
* warm: simulated data cached, every estimate redone (the estimates cache is deleted);
* cached: data and estimates cached (scoring and report only).

Target (issue 5): warm <= 30 s on the 2-core development machine.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_WARM_S = 30.0


def stages(out: Path) -> str:
    """The report's own account of the run's stages (its provenance "wall time" row)."""
    for line in (out / "report.md").read_text().splitlines():
        if line.startswith("| wall time |"):
            return line.split("|")[2].strip()
    return "?"


def study_run(out: Path, workers: int | None) -> float:
    """Wall time [s] of ``study run --out OUT --quiet`` in a new interpreter."""
    cmd = [sys.executable, "-c", "from study.cli import app; app()", "run", "--out", str(out),
           "--quiet"]
    if workers is not None:
        cmd += ["--workers", str(workers)]
    start = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: a temp dir)")
    ap.add_argument("--workers", type=int, default=None, help="local worker processes")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_study_"))
    shutil.rmtree(out / ".cache", ignore_errors=True)
    cold = study_run(out, args.workers)
    cold_stages = stages(out)
    shutil.rmtree(out / ".cache" / "estimates", ignore_errors=True)
    warm = study_run(out, args.workers)
    warm_stages = stages(out)
    cached = study_run(out, args.workers)
    cached_stages = stages(out)
    if "simulated now" in warm_stages:
        print("warning: the warm run simulated again: the simulator's code changed during the "
              "benchmark (the dataset cache key hashes it); run it again", file=sys.stderr)
    print(f"study run (reference study, all registered estimators), {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}:")
    print(f"  cold   (simulate + estimate + report):   {cold:6.1f} s  ({cold_stages})")
    print(f"  warm   (cached data, estimate + report): {warm:6.1f} s  ({warm_stages})  "
          f"[target <= {TARGET_WARM_S:.0f} s: {'met' if warm <= TARGET_WARM_S else 'MISSED'}]")
    print(f"  cached (data and estimates cached):      {cached:6.1f} s  ({cached_stages})")
    print(f"  output: {out}")


if __name__ == "__main__":
    main()
