"""Scoring every (estimator, cell): the tidy metrics table, the estimates, the failures.

The one scorer of the toolkit (simulated studies and logs alike): :func:`truth_table` takes
what the metrics need from a run's samples, :func:`score_all` applies
:func:`study.metrics.score` with the warm-up and speed-gate policies.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from study.metrics import METRIC_INFO, METRICS, score, tyre_utilisation
from study.result import FAILED_METRICS, METRICS_COLUMNS


def truth_table(samples: pd.DataFrame) -> pd.DataFrame:
    if "true_vy" not in samples.columns:
        raise ValueError("dataset: samples lack true_vy; the estimators cannot be scored")
    out = samples[["t", "true_vy"]].copy()
    if "true_sideslip" in samples.columns:
        out["true_sideslip"] = samples["true_sideslip"].to_numpy()
    elif "true_vx" in samples.columns:
        out["true_sideslip"] = np.arctan2(samples["true_vy"], samples["true_vx"])
    else:
        out["true_sideslip"] = np.nan
    out["vx"] = samples["vx"].to_numpy() if "vx" in samples.columns else np.nan
    # The speed gate's reference: the true speed where known, else the ESP's.
    speed = out["vx"].to_numpy(dtype=float)
    if "true_vx" in samples.columns:
        true_vx = samples["true_vx"].to_numpy(dtype=float)
        speed = np.where(np.isfinite(true_vx), true_vx, speed)
    out["speed"] = speed
    # What the limit metrics read: the true friction and tyre utilisation, and the measured
    # channels of the kinematic envelope (NaN where the data lacks them).
    n = len(samples)

    def col(name: str) -> np.ndarray:
        return (samples[name].to_numpy(dtype=float) if name in samples.columns
                else np.full(n, np.nan))
    out["mu"] = col("mu")
    out["utilisation"] = tyre_utilisation(out["t"].to_numpy(dtype=float), col("true_vx"),
                                          col("true_vy"), col("true_yaw_rate"), out["mu"])
    out["ay"] = col("ay")
    out["yaw_rate"] = col("yaw_rate")
    # The report's regimes read the lateral acceleration (dvy/dt + yaw rate * vx) from it.
    if "true_yaw_rate" in samples.columns:
        out["true_yaw_rate"] = samples["true_yaw_rate"].to_numpy()
    return out


def score_all(entries, cells, done, truths, warmup, scoring):
    """The tidy metrics table, the estimates and the failures of every (estimator, cell).

    Parameters
    ----------
    entries : sequence of EstimatorEntry
    cells : DataFrame
        ``cell``, ``speed_kmh`` [km/h], ``mu`` [1] of each cell.
    done : mapping
        (estimator, cell) -> an :func:`study.tasks.estimate_task` result.
    truths : mapping
        Cell -> :func:`truth_table` of its samples.
    warmup : WarmupPolicy
    scoring : ScoringPolicy

    Returns
    -------
    metrics, estimates, failures : DataFrame
        Tidy metrics (:data:`study.result.METRICS_COLUMNS`); every scored estimate with
        ``estimator``, ``cell``, ``t`` first; the failed cells with their error.
    """
    rows, frames, failures = [], [], []
    labels: list[tuple[str, str, int]] = []  # (estimator, cell, rows) of each frame
    arrays: dict[str, dict[str, np.ndarray]] = {}  # a cell's truth columns, read once

    def truth_of(cell: str) -> dict[str, np.ndarray]:
        if cell not in arrays:
            truth = truths[cell]
            arrays[cell] = {c: truth[c].to_numpy() for c in
                            ("t", "true_vy", "true_sideslip", "vx", "speed", "mu",
                             "utilisation", "ay", "yaw_rate") if c in truth.columns}
        return arrays[cell]
    for e in entries:
        for cell, speed, mu in zip(cells["cell"], cells["speed_kmh"], cells["mu"],
                                   strict=True):
            res = done[(e.name, cell)]
            base = {"estimator": e.name, "cell": cell, "speed_kmh": float(speed),
                    "mu": float(mu)}
            values: dict[str, float] = {}
            error = res["error"]
            if error is None:
                frame, truth = res["frame"], truth_of(cell)
                vx = frame["vx"] if "vx" in frame.columns else truth["vx"]
                try:
                    values = score(
                        truth["t"], truth["true_vy"], truth["true_sideslip"],
                        frame["vy"].to_numpy(), np.asarray(vx, float),
                        vy_var=frame["vy_var"].to_numpy() if "vy_var" in frame else None,
                        nis=frame["nis"].to_numpy() if "nis" in frame else None,
                        nis_dof=frame["nis_dof"].to_numpy() if "nis_dof" in frame else None,
                        exclude_s=warmup.exclude_s, speed_m_s=truth["speed"],
                        min_speed_m_s=scoring.min_speed_m_s,
                        mu_hat=frame["mu"].to_numpy() if "mu" in frame else None,
                        mu_var=frame["mu_var"].to_numpy() if "mu_var" in frame else None,
                        true_mu=truth.get("mu"), utilisation=truth.get("utilisation"),
                        envelope=(truth["vx"], truth["ay"], truth["yaw_rate"])
                        if "ay" in truth and "yaw_rate" in truth else None,
                        events=res.get("events"))
                    values["us_per_step"] = float(res["us_per_step"])
                    frames.append(frame)
                    labels.append((e.name, cell, len(frame)))
                except ValueError as exc:
                    error = f"{type(exc).__name__}: {exc}"
            if error is not None:
                failures.append({**base, "error": error})
                values = dict.fromkeys(FAILED_METRICS, np.nan)
            for m in METRICS:  # fixed metric order in the tidy table
                if m.name in values:
                    rows.append({**base, "metric": m.name, "unit": METRIC_INFO[m.name].unit,
                                 "value": float(values[m.name]), "error": error or ""})
    metrics = pd.DataFrame(rows, columns=METRICS_COLUMNS)
    if frames:
        # The labels as whole columns of the joined table: one assign per frame cost about
        # as much as the scoring itself.
        estimates = pd.concat(frames, ignore_index=True)
        n = [k for *_, k in labels]
        which = np.repeat(np.arange(len(labels)), n)
        for col, pos in (("estimator", 0), ("cell", 1)):
            # The column type assign gives a string; taken from one value per frame (a
            # string column from an object array of every row costs as much again).
            names = pd.Series([lab[pos] for lab in labels]).astype(
                pd.DataFrame({col: [""]}).dtypes[col])
            estimates[col] = names.take(which).array
    else:
        estimates = pd.DataFrame(columns=["estimator", "cell", "t", "vy"])
    front = ["estimator", "cell", "t"]
    estimates = estimates[front + [c for c in estimates.columns if c not in front]]
    return metrics, estimates, pd.DataFrame(
        failures, columns=["estimator", "cell", "speed_kmh", "mu", "error"])
