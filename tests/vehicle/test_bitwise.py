"""Open-loop records with the default sensor spec and no faults stay what the shipped LSTM
checkpoints were trained on (issue 10: only the closed-loop DLC records may change).

History. The first pins were SHA-256 hashes of the records (``dataset_hash``), recorded on commit
09a983a. They stopped reproducing with the code unchanged: commit 06a7ad8, where they were last
pinned, gives another hash on CI's machine and on the development machine of 2026-12-20, and
``pandas.util.hash_pandas_object`` gives different hashes of the same bytes under pandas 2 and 3.
A bitwise pin tests the machine, not the simulator. The records are now compared with values
stored in ``tests/vehicle/data/open_loop_records.npz`` (recorded on 2026-12-20 by running this
file as a script on the commit that added it): every 20th sample of every run of the ``smoke`` and
``train-small`` grids and the mean of every channel per run, within :data:`RELATIVE` of each
channel's range. Last-digit rounding moves a record by ~1e-13 of that; a change to the plant, the
sensors, a grid or a seed moves it by far more than 1e-9 (the test of the comparison itself
below shows a 1e-7 change in one sample being caught).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vehicle.grids import grid
from vehicle.simulate import simulate

REFERENCE = Path(__file__).parent / "data" / "open_loop_records.npz"
GRIDS = ("smoke", "train-small")
STRIDE = 20
#: Allowed difference as a fraction of the channel's range over the grid.
RELATIVE = 1e-9


def _summary(grid_name: str) -> dict[str, np.ndarray]:
    ds = simulate(grid(grid_name), workers=1 if grid_name == "smoke" else 2)
    s = ds.samples
    cols = [c for c in s.columns if c != "run_id"]
    values = s[cols].to_numpy(dtype=float)
    run = s["run_id"].to_numpy()
    runs = np.unique(run)
    means = np.stack([values[run == r].mean(axis=0) for r in runs])
    return {f"{grid_name}/columns": np.array(cols), f"{grid_name}/samples": values[::STRIDE],
            f"{grid_name}/run_means": means, f"{grid_name}/n_samples": np.array(len(s)),
            f"{grid_name}/runs": ds.runs.astype(str).to_numpy(dtype=str)}


def _differences(now: dict[str, np.ndarray], ref: np.lib.npyio.NpzFile,
                 grid_name: str) -> list[str]:
    """What differs between a summary and the stored one, beyond last-digit rounding."""
    k = f"{grid_name}/"
    problems = []
    for exact in ("columns", "n_samples", "runs"):
        if not np.array_equal(now[k + exact], ref[k + exact]):
            problems.append(f"{grid_name}: {exact} differ")
    if problems:
        return problems
    ref_samples = ref[k + "samples"]
    scale = np.ptp(ref_samples, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    for part in ("samples", "run_means"):
        err = np.abs(now[k + part] - ref[k + part]) / scale
        if not np.all(err <= RELATIVE):
            col = str(now[k + "columns"][int(np.nanargmax(np.nanmax(err, axis=0)))])
            problems.append(f"{grid_name}: {part} differ (largest {np.nanmax(err):.3g} of the "
                            f"range, in {col})")
    return problems


@pytest.fixture(scope="module")
def reference():
    with np.load(REFERENCE) as ref:
        yield dict(ref)


@pytest.mark.parametrize("grid_name", GRIDS)
def test_open_loop_grids_are_unchanged(reference, grid_name):
    assert _differences(_summary(grid_name), reference, grid_name) == []


def test_the_comparison_sees_a_small_change(reference):
    """The tolerance is not so wide that a real change passes: 1e-7 of one channel's range in
    one sample, and one swapped run, are both reported."""
    now = {k: v.copy() for k, v in reference.items() if k.startswith("smoke/")}
    col = list(now["smoke/columns"]).index("true_vy")
    span = np.ptp(now["smoke/samples"][:, col])
    now["smoke/samples"][7, col] += 1e-7 * span
    assert _differences(now, reference, "smoke") == [
        "smoke: samples differ (largest 1e-07 of the range, in true_vy)"]
    now = {k: v.copy() for k, v in reference.items() if k.startswith("smoke/")}
    now["smoke/runs"] = now["smoke/runs"][::-1]
    assert _differences(now, reference, "smoke") == ["smoke: runs differ"]


if __name__ == "__main__":  # re-record (only when a change to the records is intended)
    REFERENCE.parent.mkdir(exist_ok=True)
    summary: dict[str, np.ndarray] = {}
    for name in GRIDS:
        summary.update(_summary(name))
    np.savez_compressed(REFERENCE, **summary)
    print(REFERENCE, REFERENCE.stat().st_size, "bytes")
