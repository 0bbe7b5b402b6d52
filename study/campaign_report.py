"""The report of a Monte Carlo campaign (:mod:`study.campaign`).

What it states, per estimator, over the campaign's records:

* the error distribution: P50, P95 and maximum of the per-record RMSE of vy [m/s] and of the
  sideslip [deg] (the latter gated by speed like every study's, see :mod:`study.metrics`);
* the failure rate per fault class: a record *fails* when the estimator is no better than
  saying vy = 0 (normalised RMSE >= 1) on a record with lateral excitation (RMS of true vy
  >= 0.05 m/s), or returned no estimate;
* the rate of physically unreasonable outputs
  (:func:`study.metrics.unreasonable_fraction`);
* the worst records, with everything that replays each (campaign file, seed, record index and
  the drawn scenario).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from study.atomic import write_csv_atomic, write_text_atomic
from study.campaign_draw import campaign_label
from study.outdir import check_out_dir
from study.provenance import git_commit, machine, now_utc, package_version

#: A record with less lateral velocity than this (RMS of true vy, m/s) cannot fail: there is
#: nothing to estimate and any small error is a large normalised one.
MIN_EXCITATION_M_S = 0.05


def _wide(metrics: pd.DataFrame, metric: str) -> pd.DataFrame:
    m = metrics[metrics["metric"] == metric]
    return m.pivot_table(index="cell", columns="estimator", values="value", aggfunc="first")


def summary_table(result) -> pd.DataFrame:
    """One row per estimator: error quantiles, failure and unreasonable-output rates."""
    rmse = _wide(result.metrics, "rmse_vy")
    side = _wide(result.metrics, "rmse_sideslip_deg")
    fail = failure_matrix(result)
    unr = result.unreasonable.pivot_table(index="cell", columns="estimator", values="fraction",
                                          aggfunc="first") if not result.unreasonable.empty \
        else pd.DataFrame()
    rows = []
    for name in rmse.columns:
        v = rmse[name].to_numpy(float)
        s = side[name].to_numpy(float) if name in side else np.full(1, np.nan)
        u = unr[name].to_numpy(float) if name in unr else np.full(1, np.nan)
        rows.append({
            "estimator": name,
            "records": int(np.isfinite(v).sum()),
            "rmse_vy_p50": np.nanpercentile(v, 50), "rmse_vy_p95": np.nanpercentile(v, 95),
            "rmse_vy_max": np.nanmax(v),
            "sideslip_p50_deg": np.nanpercentile(s, 50) if np.isfinite(s).any() else np.nan,
            "sideslip_p95_deg": np.nanpercentile(s, 95) if np.isfinite(s).any() else np.nan,
            "sideslip_max_deg": np.nanmax(s) if np.isfinite(s).any() else np.nan,
            "failure_rate": float(fail[name].mean()) if name in fail else np.nan,
            "unreasonable_samples": float(np.nanmean(u)) if np.isfinite(u).any() else np.nan,
            "records_with_unreasonable": float(np.mean(u > 0)) if np.isfinite(u).any()
            else np.nan,
        })
    return pd.DataFrame(rows).sort_values("rmse_vy_p95").reset_index(drop=True)


def failure_matrix(result) -> pd.DataFrame:
    """cell x estimator: True where the estimator failed the record (see the module doc)."""
    nrmse = _wide(result.metrics, "nrmse_vy")
    rmse = _wide(result.metrics, "rmse_vy")
    # RMS of the true vy of each record = RMSE / normalised RMSE (any estimator will do).
    excitation = (rmse / nrmse.reindex_like(rmse)).median(axis=1)
    names = rmse.columns
    out = pd.DataFrame(False, index=rmse.index, columns=names)
    for name in names:
        bad = ~np.isfinite(rmse[name].to_numpy(float))
        if name in nrmse:
            nr = nrmse[name].reindex(rmse.index).to_numpy(float)
            excited = excitation.to_numpy(float) >= MIN_EXCITATION_M_S
            bad |= excited & (nr >= 1.0)
        out[name] = bad
    return out


def fault_table(result) -> pd.DataFrame:
    """Failure rate per fault class (rows) and estimator (columns), with record counts."""
    fail = failure_matrix(result)
    fault = result.records.set_index("cell")["fault"].reindex(fail.index)
    table = fail.groupby(fault).mean()
    table.insert(0, "records", fail.groupby(fault).size())
    return table


def worst_records(result, n: int = 3) -> pd.DataFrame:
    """The ``n`` records of largest vy RMSE per estimator, with what replays each."""
    rmse = result.metrics[result.metrics["metric"] == "rmse_vy"]
    recs = result.records.set_index("cell")
    rows = []
    for name, m in rmse.groupby("estimator"):
        for _, row in m.sort_values("value", ascending=False).head(n).iterrows():
            r = recs.loc[row["cell"]]
            rows.append({"estimator": name, "record": int(r["record"]), "rmse_vy": row["value"],
                         "vehicle": r["vehicle"], "variant": int(r["variant"]),
                         "manoeuvre": r["manoeuvre"], "speed_kmh": r["speed_kmh"],
                         "mu": r["mu"], "bank_deg": r["road_bank_deg"],
                         "grade_deg": r["road_grade_deg"], "mu_right": r["road_mu_right"],
                         "mu_step_to": r["road_mu_step_to"], "fault": r["fault"],
                         "seed": int(r["seed"])})
    return pd.DataFrame(rows)


def _fmt(x: Any, digits: int = 3) -> str:
    if isinstance(x, float | np.floating):
        return "n/a" if not np.isfinite(x) else f"{x:.{digits}f}"
    return str(x)


def _md(frame: pd.DataFrame, digits: int = 3) -> str:
    cols = list(frame.columns)
    lines = ["| " + " | ".join(str(c) for c in cols) + " |",
             "|" + "|".join("---" for _ in cols) + "|"]
    for _, row in frame.iterrows():
        lines.append("| " + " | ".join(_fmt(row[c], digits) for c in cols) + " |")
    return "\n".join(lines)


def render(result) -> str:
    """The campaign report as markdown."""
    c = result.campaign
    st = result.stats
    summary = summary_table(result)
    lines = [
        f"# Monte Carlo campaign: {c.name}",
        "",
        c.description,
        "",
        f"{st['n_records']} records drawn from seed {c.spec.seed} "
        f"({st['simulated']} simulated now, the rest from the cache); wall time "
        f"{st['wall_s']:.0f} s on {st['scheduler']}.",
        "",
        "## Error distribution per estimator",
        "",
        "Per-record RMSE of lateral velocity [m/s] and of sideslip [deg] (sideslip scored only "
        "above the speed gate); *failure*: normalised RMSE >= 1 (no better than vy = 0) on a "
        f"record with RMS true vy >= {MIN_EXCITATION_M_S} m/s, or no estimate; *unreasonable*: "
        "share of samples outside the physical envelope (|vy| > 0.5 m/s + min(tan 20 deg |vx|,"
        " integral of |ay - r vx|)).",
        "",
        _md(summary),
        "",
        "## Failure rate per fault class",
        "",
        _md(fault_table(result).reset_index().rename(columns={"index": "fault"})),
        "",
        "## Worst records",
        "",
        "Each row replays with `study.campaign.draw_records(load_campaign(FILE).spec)[record]`"
        " (same campaign file and seed), simulated on `vehicle` variant `variant`.",
        "",
        _md(worst_records(result)),
        "",
        "## Provenance",
        "",
        f"- toolkit {package_version()}, commit {git_commit()}, generated {now_utc()}",
        f"- campaign file: {campaign_label(c.source)}",
        f"- machine: {json.dumps(machine())}",
        "- spec: `" + json.dumps(result.provenance.get("spec", {}), sort_keys=True) + "`",
        "",
    ]
    return "\n".join(lines)


def write_campaign_outputs(result, out_dir: str | Path) -> list[Path]:
    """``metrics.csv``, ``records.csv``, ``summary.csv`` and ``report.md``, atomically."""
    out = check_out_dir(out_dir, "campaign")
    return [write_csv_atomic(result.metrics, out / "metrics.csv"),
            write_csv_atomic(result.records, out / "records.csv"),
            write_csv_atomic(summary_table(result), out / "summary.csv"),
            write_text_atomic(render(result), out / "report.md")]
