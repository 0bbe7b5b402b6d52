"""The LSTM estimators' ONNX export against their own NumPy ``run`` (not only against torch).

Exports ``lstm`` and ``lstm5``, runs onnxruntime on every full window of the 70 km/h reference
DLC at mu 0.3, 0.5, 0.85 and 1.0 and prints the largest |vy_onnx - vy_run| [m/s] (the estimator's
float32 NumPy path; from the window's last sample on).

    python benchmarks/lstm_onnx_check.py
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from estimators.onnx_export import export_onnx  # noqa: E402
from estimators.onnx_io import onnx_session  # noqa: E402
from estimators.registry import make  # noqa: E402
from vehicle.grids import dlc_scenario  # noqa: E402
from vehicle.simulate import simulate  # noqa: E402


def main() -> int:
    ds = simulate([dlc_scenario(70.0, mu, seed=0) for mu in (0.3, 0.5, 0.85, 1.0)], workers=1)
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("lstm", "lstm5"):
            est = make(name)
            sess = onnx_session(export_onnx(name, Path(tmp) / f"{name}.onnx"))
            worst = 0.0
            for i in range(len(ds.runs)):
                st = ds.stream(i)
                vy = est.run(st)["vy"].to_numpy()
                channels = list(est.required_channels)
                n = est.model_.seq_len
                z = st[channels].to_numpy(np.float32)
                windows = np.ascontiguousarray(sliding_window_view(z, (n, len(channels)))[:, 0])
                got = sess.run(["vy"], {"window": windows})[0].reshape(-1)
                worst = max(worst, float(np.max(np.abs(got - vy[n - 1:]))))
            print(f"{name}: max |vy_onnx - vy_run| over {len(ds.runs)} records {worst:.3g} m/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
