"""Training-data fingerprints: identify a dataset by its content, compared with a tolerance.

A bit-exact hash of simulated data differs from one CPU to another (the 16th digit of a
floating-point sum depends on the instruction set), so a checkpoint trained on the reference
grid would be reported as "trained on other data" on every other machine. A fingerprint is
instead a few statistics of every column (mean, standard deviation, minimum, maximum and
:data:`QUANTILES`) plus the sample and run counts; two fingerprints match when the counts are
equal and every statistic agrees within :data:`RELATIVE_TOLERANCE` of its column's standard
deviation. Bit-level noise moves them by ~1e-12 of that; another grid, vehicle, sensor set or
simulator change moves them by far more than 1e-3.

The fingerprint of a checkpoint's training data is stored in its JSON under the top-level key
:data:`CHECKPOINT_KEY`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

#: Top-level key of a checkpoint's JSON holding its training data's fingerprint.
CHECKPOINT_KEY = "training_data_fingerprint"
#: Quantiles of each column in a fingerprint.
QUANTILES = (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99)
#: Statistics agree when within this fraction of their column's standard deviation.
RELATIVE_TOLERANCE = 1e-3
#: Columns that are bookkeeping, not content.
SKIP_COLUMNS = ("run_id",)
FORMAT = "column-statistics/1"


def _stat_names() -> list[str]:
    return ["mean", "std", "min", "max", *(f"q{round(q * 100):02d}" for q in QUANTILES)]


def data_fingerprint(samples: pd.DataFrame, *, n_runs: int | None = None,
                     generator: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The fingerprint of a samples table.

    Parameters
    ----------
    samples : DataFrame
        One row per sample (``run_id``, ``t`` and channels, SI units).
    n_runs : int, optional
        Number of runs (default: distinct ``run_id`` values).
    generator : mapping, optional
        What generated the data (grid, vehicle, sensors), recorded for the reader.

    Returns
    -------
    dict
        JSON-able: ``format``, ``n_samples``, ``n_runs``, ``generator``, ``columns`` (column ->
        statistic -> value; NaN samples are left out, an all-NaN column has nulls).
    """
    cols: dict[str, dict[str, float | None]] = {}
    names = _stat_names()
    for name in samples.columns:
        if name in SKIP_COLUMNS or not pd.api.types.is_numeric_dtype(samples[name]):
            continue
        v = samples[name].to_numpy(dtype=float)
        v = v[np.isfinite(v)]
        if not len(v):
            cols[name] = dict.fromkeys(names)
            continue
        values = [v.mean(), v.std(), v.min(), v.max(), *np.quantile(v, QUANTILES)]
        cols[name] = {k: float(x) for k, x in zip(names, values, strict=True)}
    if n_runs is None:
        n_runs = int(samples["run_id"].nunique()) if "run_id" in samples.columns else 1
    return {"format": FORMAT, "n_samples": int(len(samples)), "n_runs": int(n_runs),
            "generator": dict(generator or {}), "relative_tolerance": RELATIVE_TOLERANCE,
            "columns": cols}


def compare_fingerprints(trained: Mapping[str, Any], now: Mapping[str, Any],
                         rtol: float = RELATIVE_TOLERANCE) -> tuple[bool, str]:
    """Whether two fingerprints describe the same data, and the largest difference found.

    Parameters
    ----------
    trained, now : mapping
        Fingerprints (:func:`data_fingerprint`).
    rtol : float
        Tolerance as a fraction of each column's standard deviation (of ``now``).

    Returns
    -------
    matches : bool
    detail : str
        ``""`` when they match; else the first count or the largest statistic that differs,
        with both values.
    """
    if trained.get("format") != now.get("format"):
        return False, f"fingerprint format {trained.get('format')!r} vs {now.get('format')!r}"
    for key in ("n_samples", "n_runs"):
        if trained.get(key) != now.get(key):
            return False, f"{key} {trained.get(key)} vs {now.get(key)}"
    a, b = trained.get("columns", {}), now.get("columns", {})
    if set(a) != set(b):
        diff = sorted(set(a) ^ set(b))
        return False, f"columns differ: {', '.join(diff)}"
    worst = (0.0, "")
    for col in sorted(b):
        scale = b[col].get("std")
        scale = abs(scale) if scale else 0.0
        for stat, y in b[col].items():
            x = a[col].get(stat)
            if x is None or y is None:
                if x is not y:
                    return False, f"{col} {stat}: {x} vs {y}"
                continue
            # A constant column (std 0) must agree to rounding of its own value.
            tol = rtol * scale if scale > 0 else 1e-9 * max(abs(x), abs(y), 1.0)
            excess = abs(x - y) / tol if tol > 0 else 0.0
            if excess > worst[0]:
                worst = (excess, f"{col} {stat}: {x:.6g} vs {y:.6g}")
    if worst[0] > 1.0:
        return False, worst[1]
    return True, ""
