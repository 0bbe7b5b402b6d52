"""ONNX export of every shipped learned window network against its NumPy path (issue 22).

Usage::

    PYTHONPATH=. python benchmarks/learned_onnx.py            # the 12 reference DLC records
    PYTHONPATH=. python benchmarks/learned_onnx.py --records 2

Simulates the reference study's DLC grid (``study/studies/reference.toml``: 30/50/70 km/h x
mu 0.3/0.5/0.85/1.0, left then right DLC, cell ``i`` seed 2000 + i, sedan_d, default sensors),
exports each shipped learned checkpoint (:func:`estimators.onnx_export.export_onnx`), runs the
model with onnxruntime on every sample's window of every record
(:func:`estimators.learned.export.stream_inputs`) and prints, per estimator, the largest
|vy_onnx - vy_numpy| [m/s] and |vy_var_onnx / vy_var_numpy - 1| over all samples, the NumPy
path being the estimator's own float64 ``run``. ``lstm`` / ``lstm5`` are checked against torch
by ``tests/estimators/test_lstm_onnx.py`` and are not in this table.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

import estimators
from estimators.learned.checkpoint import SHIPPED
from estimators.learned.export import compare
from estimators.onnx_export import export_onnx
from estimators.onnx_io import onnx_session
from vehicle.grids import dlc_grid
from vehicle.simulate import simulate


def main(argv: list[str] | None = None) -> None:
    """Print the comparison table (markdown)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=12, help="first N DLC records (12)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    data = simulate(dlc_grid()[:args.records], workers=2)
    streams = [data.stream(i) for i in range(args.records)]
    print(f"{args.records} records, {sum(len(s) for s in streams)} samples, simulated in "
          f"{time.perf_counter() - t0:.0f} s")
    print("| estimator | inputs | max abs vy diff [m/s] | max rel vy_var diff | "
          "max abs vy_var diff [m^2/s^2] | smallest vy_var [m^2/s^2] |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name in SHIPPED:
            path = export_onnx(name, Path(tmp) / f"{name}.onnx")
            session = onnx_session(path)
            est = estimators.make(name)
            res = [compare(est, path, s, session) for s in streams]
            shapes = ", ".join(f"{i.name} {i.shape[1:]}" for i in session.get_inputs())
            print(f"| `{name}` | {shapes} | {max(r['vy_m_s'] for r in res):.1e} | "
                  f"{max(r['vy_var_rel'] for r in res):.1e} | "
                  f"{max(r['vy_var_m2_s2'] for r in res):.1e} | "
                  f"{min(r['vy_var_min'] for r in res):.1e} |", flush=True)
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
