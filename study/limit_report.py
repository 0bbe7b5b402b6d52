"""The report's section on the limit of adhesion (issue 18), for every study.

What it states, from ``metrics.csv`` (:mod:`study.metrics`) and the truth:

* the records: the largest true sideslip from the direction of travel, the samples where the
  true tyre utilisation exceeds :data:`study.metrics.HIGH_UTILISATION`, and whether the car
  spins (|sideslip| > :data:`study.metrics.SPIN_SIDESLIP_DEG`);
* per estimator and record, the samples outside the kinematic envelope (the campaign report's
  "unreasonable" samples), the mean NEES of vy, mu-hat's RMSE where the tyres are highly
  utilised, and the spins it flagged in ``events_``;
* the figures of :mod:`study.limit_figures`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from study.metrics import HIGH_UTILISATION, SPIN_SIDESLIP_DEG, travel_sideslip_deg


def _wide(result, metric: str) -> pd.DataFrame:
    m = result.metrics[result.metrics["metric"] == metric]
    if m.empty:
        return pd.DataFrame()
    return m.pivot_table(index="cell", columns="estimator", values="value", aggfunc="first")


def _fmt(v: float, fmt: str) -> str:
    return "n/a" if not np.isfinite(v) else fmt.format(v)


def _labels(result) -> dict[str, str]:
    """Estimator name -> as shown: an oracle marked † (as :func:`study.report.labels`)."""
    return {e.name: f"{e.name} †" if getattr(e, "oracle", False) else e.name
            for e in result.estimators}


def _table(result, wide: pd.DataFrame, fmt: str, names: list[str]) -> list[str]:
    label = _labels(result)
    lines = ["| record | " + " | ".join(label.get(n, n) for n in names) + " |",
             "|---|" + "---:|" * len(names)]
    for c in result.cells["cell"]:
        row = [_fmt(float(wide.at[c, n]) if c in wide.index and n in wide.columns else np.nan,
                    fmt) for n in names]
        lines.append(f"| {c} | " + " | ".join(row) + " |")
    return lines


def records_table(result) -> pd.DataFrame:
    """One row per cell: largest true travel sideslip [deg] and highly utilised samples
    (scored samples, as the metrics), and the spin flag."""
    spin = _wide(result, "true_spin")
    rows = []
    for _, c in result.cells.iterrows():
        truth = result.truth[result.truth["cell"] == c["cell"]]
        t = truth["t"].to_numpy(dtype=float)
        keep = t - t[0] >= result.warmup.exclude_s - 1e-9
        if "speed" in truth and result.scoring.min_speed_m_s > 0:
            keep &= np.abs(truth["speed"].to_numpy(dtype=float)) >= result.scoring.min_speed_m_s
        beta = travel_sideslip_deg(truth["true_sideslip"].to_numpy(dtype=float)[keep])
        util = (truth["utilisation"].to_numpy(dtype=float)[keep] if "utilisation" in truth
                else np.full(int(keep.sum()), np.nan))
        flag = spin.loc[c["cell"]].max() if c["cell"] in spin.index else np.nan
        rows.append({"record": c["cell"], "vehicle": c.get("vehicle", ""),
                     "faults": c.get("faults", ""),
                     "max_sideslip_deg": float(np.nanmax(beta)) if np.isfinite(beta).any()
                     else np.nan,
                     "high_util_samples": int(np.sum(util > HIGH_UTILISATION)),
                     "spin": bool(flag == 1.0)})
    return pd.DataFrame(rows)


def section(result, figure_files: list[tuple[str, str]]) -> list[str]:
    """Markdown lines of the section ("## At the limit of adhesion")."""
    names = [e.name for e in result.estimators]
    label = _labels(result)
    rec = records_table(result)
    out = ["## At the limit of adhesion", "",
           f"Tyre utilisation: |a| / (μ g), the true body acceleration of the CoG (from the "
           f"truth's vx, vy and yaw rate) over what the true friction allows; μ̂ is scored on "
           f"the scored samples where it exceeds {HIGH_UTILISATION:g} (friction is observable "
           f"only there). A spin: the true sideslip from the direction of travel beyond "
           f"{SPIN_SIDESLIP_DEG:g}° on a scored sample. *Unreasonable*: samples of the whole "
           "record outside the kinematic envelope of the campaign report (|vy| > 0.5 m/s + "
           "min(tan 20° |vx|, ∫|ay − r vx| dt), measured channels; a non-finite vy counts); "
           "on a spinning record a correct estimate beyond 20° counts too.", ""]
    show = rec.copy()
    show["max_sideslip_deg"] = show["max_sideslip_deg"].map(lambda v: _fmt(v, "{:.1f}"))
    show["spin"] = show["spin"].map({True: "**spin**", False: "no"})
    cols = [c for c in show.columns if c not in ("vehicle", "faults") or show[c].astype(bool).any()]
    out += ["| " + " | ".join(cols) + " |", "|---|" + "---:|" * (len(cols) - 1)]
    out += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for _, r in show.iterrows()]
    unr = _wide(result, "unreasonable_samples")
    if not unr.empty:
        total = unr.sum(axis=0)
        out += ["", "### Samples outside the kinematic envelope", "",
                "Total over the records: " + ", ".join(
                    f"{label[n]} {int(total[n])}" for n in names if n in total.index) + ".", ""]
        out += _table(result, unr, "{:.0f}", names)
    nees = _wide(result, "nees_mean")
    if not nees.empty:
        with_var = [n for n in names if n in nees.columns]
        med = nees.median(axis=0)
        out += ["", "### Mean NEES of vy (consistent: 1)", "",
                "Median over the records: " + ", ".join(
                    f"{label[n]} {med[n]:.3g}" for n in with_var) + ".", ""]
        out += _table(result, nees, "{:.3g}", with_var)
    mu = _wide(result, "mu_rmse_high_util")
    if not mu.empty:
        n_hi = _wide(result, "n_high_util")
        with_mu = [n for n in names if n in mu.columns]
        out += ["", f"### μ̂ where the tyre utilisation > {HIGH_UTILISATION:g}", "",
                "RMSE of μ̂ against the true μ [1] (samples scored in brackets)."]
        pooled = []
        for n in with_mu:
            r, k = mu[n].to_numpy(float), n_hi.reindex(mu.index)[n].to_numpy(float)
            ok = np.isfinite(r) & (k > 0)
            if ok.any():
                pooled_rmse = np.sqrt(np.sum(r[ok] ** 2 * k[ok]) / np.sum(k[ok]))
                pooled.append(f"{label[n]} {pooled_rmse:.4f}")
        if pooled:
            out += ["Over all records' highly utilised samples: " + ", ".join(pooled) + "."]
        out += [""]
        lines = ["| record | " + " | ".join(label[n] for n in with_mu) + " |",
                 "|---|" + "---:|" * len(with_mu)]
        for c in result.cells["cell"]:
            row = []
            for n in with_mu:
                v = float(mu.at[c, n]) if c in mu.index else np.nan
                k = float(n_hi.at[c, n]) if c in n_hi.index and n in n_hi.columns else np.nan
                row.append(f"{_fmt(v, '{:.4f}')} ({_fmt(k, '{:.0f}')})")
            lines.append(f"| {c} | " + " | ".join(row) + " |")
        out += lines
    spins = _wide(result, "spin_events")
    spinning = set(rec.loc[rec["spin"], "record"])
    out += ["", "### Spins", "",
            f"Records where the truth spins: {len(spinning)} of {len(rec)}"
            + (f" ({', '.join(sorted(spinning))})" if spinning else "") + "."]
    if spins.empty:
        out += ["No estimator's `events_` reached the study (none flags a spin here)."]
    else:
        for n in names:
            if n not in spins.columns:
                continue
            flagged = {c for c, v in spins[n].items() if np.isfinite(v) and v > 0}
            out.append(f"- {label[n]}: spin events in {len(flagged)} record(s), "
                       f"{len(flagged & spinning)} of the {len(spinning)} spinning; "
                       f"{int(np.nansum(spins[n].to_numpy(float)))} event(s) in all.")
    out += [""]
    for title, path in figure_files:
        out += [f"![{title}]({path})", ""]
    return out
