"""The exported C step of every classical estimator against its Python ``run`` on the 12
reference DLC records, and the C step's cost.

For each classical estimator: ``study export NAME --format c`` (the study's settings), compiled
with ``cc -std=c99 -O2 -ffp-contract=off``, driven on every reference record; the largest
|vy_C - vy_Python| over all samples, and the driver's ``--bench`` time per step on the 70 km/h,
mu 1 record. Writes ``benchmarks/results/export_c.json``.

    python benchmarks/export_c_check.py
"""

from __future__ import annotations

import io
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from study.config import load_study  # noqa: E402
from study.export_c import classical_names, export_c_folder  # noqa: E402
from study.runner import study_estimators  # noqa: E402
from vehicle.simulate import simulate  # noqa: E402

CLASSICAL = ("kinematic", "luenberger", "sliding_mode", "ekf", "ukf", "linear_kf", "ekf_mu")
FLAGS = ["-std=c99", "-O2", "-ffp-contract=off"]


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def main() -> int:
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        print("no C compiler")
        return 1
    study = load_study("reference")
    ds = simulate([c.scenario for c in study.cells], vehicle=study.vehicle,
                  sensors=study.sensors, workers=2)
    records = {c.name: ds.stream(i) for i, c in enumerate(study.cells)}
    bench_cell = next(c.name for c in study.cells
                      if c.scenario.speed_kmh == 70 and c.scenario.mu == 1.0)
    known = set(classical_names(study))
    load = os.getloadavg()[0]
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in CLASSICAL:
            assert name in known, name
            folder, export = export_c_folder(name, Path(tmp) / name, study, None)
            sources = [f for f in export.files if f.endswith(".c")]
            subprocess.run([cc, *FLAGS, "-o", name, *sources, "-lm"], cwd=folder, check=True)
            est = study_estimators(study, [name])[0][0].build()  # what the export was made of
            channels = list(est.required_channels)
            worst = 0.0
            for st in records.values():
                out = subprocess.run([str(folder / name)], input=st[["t", *channels]].to_csv(
                    index=False, float_format="%.17g"), capture_output=True, text=True,
                    check=True).stdout
                c_vy = pd.read_csv(io.StringIO(out))["vy"].to_numpy()
                py_vy = est.run(st)["vy"].to_numpy()
                worst = max(worst, float(np.nanmax(np.abs(c_vy - py_vy))))
            bench = subprocess.run([str(folder / name), "--bench", "100"],
                                   input=records[bench_cell][["t", *channels]].to_csv(
                                       index=False, float_format="%.17g"),
                                   capture_output=True, text=True, check=True).stdout
            us = float(re.search(r"([0-9.]+) us/step", bench).group(1))
            rows[name] = {"max_abs_dvy_m_s": worst, "us_per_step": us,
                          "work_bytes": export.work_bytes}
            print(f"{name:13s} max |vy_C - vy_Python| {worst:.3g} m/s over {len(records)} "
                  f"records; {us:.2f} us/step; work arrays {export.work_bytes} bytes")
    result = {"command": "python benchmarks/export_c_check.py", "commit": _commit(),
              "machine": f"{platform.machine()}, {os.cpu_count()} cores",
              "load_before": load, "load_after": os.getloadavg()[0], "compiler": cc,
              "flags": FLAGS, "records": list(records), "bench_record": bench_cell,
              "estimators": rows}
    out = ROOT / "benchmarks/results/export_c.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
