"""The markdown report of a study: tables, figures, findings in numbers, provenance.

:func:`write_report` writes ``report.md`` and ``figures/*.png`` into the output folder, beside
the data outputs of :func:`study.runner.write_outputs`. Every number in the tables is the value
of ``metrics.csv`` in the table's format; the best estimator of a cell (lowest value) is bold.
Display units (deg, km/h, µs) appear only here.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from estimators.learned.checkpoint import data_dir
from study import execute, figures, limit_figures
from study.cache import write_text_atomic
from study.figures import is_grid
from study.limit_report import section as limit_section
from study.metrics import METRIC_INFO
from study.runner import NullProgress, ProgressHook, StudyResult
from study.tasks import TIMED_SAMPLES
from vehicle.params import load_vehicle
from vehicle.sensors import CHANNEL_SPEC_FIELDS, load_sensor_spec

#: Metrics with one summary table each (rows mu, columns speed), in report order.
TABLE_METRICS = ("rmse_vy", "mae_vy", "max_abs_error_vy", "rmse_sideslip_deg", "nrmse_vy",
                 "us_per_step")
FAILED = "FAILED"


def _speeds_mus(cells: pd.DataFrame) -> tuple[list[float], list[float]]:
    return sorted(cells["speed_kmh"].unique()), sorted(cells["mu"].unique())


def _values(result: StudyResult, metric: str) -> dict[tuple[str, str], float]:
    m = result.metrics[result.metrics["metric"] == metric]
    return {(e, c): v for e, c, v in zip(m["estimator"], m["cell"], m["value"], strict=True)}


def _best(values: dict[tuple[str, str], float], names: list[str], cell: str) -> str | None:
    finite = [(values[(n, cell)], n) for n in names
              if (n, cell) in values and np.isfinite(values[(n, cell)])]
    return min(finite)[1] if len(finite) > 1 else None


def metric_table(result: StudyResult, metric: str) -> str:
    """One metric as a markdown table: rows mu (and estimator), columns speed; best in bold."""
    info = METRIC_INFO[metric]
    names = [e.name for e in result.estimators]
    label = labels(result)
    values = _values(result, metric)
    failed = {(f, c) for f, c in zip(result.failures["estimator"], result.failures["cell"],
                                     strict=True)}
    cells = result.cells

    def entry(name: str, cell: str, best: str | None) -> str:
        if (name, cell) in failed:
            return FAILED
        v = values.get((name, cell), np.nan)
        text = info.format(v)
        return f"**{text}**" if name == best and info.lower_is_better else text

    lines = [f"<!-- metric: {metric} -->"]
    if is_grid(cells):
        speeds, mus = _speeds_mus(cells)
        where = {(s, m): c for c, s, m in zip(cells["cell"], cells["speed_kmh"], cells["mu"],
                                              strict=True)}
        lines.append("| μ | estimator | " + " | ".join(f"{s:g} km/h" for s in speeds) + " |")
        lines.append("|---|---|" + "---:|" * len(speeds))
        for mu in mus:
            bests = {s: _best(values, names, where[(s, mu)]) if (s, mu) in where else None
                     for s in speeds}
            for n in names:
                row = [entry(n, where[(s, mu)], bests[s]) if (s, mu) in where else ""
                       for s in speeds]
                lines.append(f"| {mu:g} | {label[n]} | " + " | ".join(row) + " |")
    else:
        lines.append("| cell | " + " | ".join(label[n] for n in names) + " |")
        lines.append("|---|" + "---:|" * len(names))
        for c in cells["cell"]:
            best = _best(values, names, c)
            lines.append(f"| {c} | " + " | ".join(entry(n, c, best) for n in names) + " |")
    return "\n".join(lines)


#: Mark of an oracle estimator in the tables, and its footnote.
ORACLE_MARK = "†"
ORACLE_NOTE = (f"{ORACLE_MARK} oracle: given the plant's own parameters (the simulated car's "
               "exact mass, inertia, geometry and tyres), an upper bound no real deployment "
               "has; compare the learned estimators with the same estimator on identified "
               "parameters.")


def labels(result: StudyResult) -> dict[str, str]:
    """Estimator name -> how the report shows it (oracles marked)."""
    return {e.name: f"{e.name} {ORACLE_MARK}" if getattr(e, "oracle", False) else e.name
            for e in result.estimators}


def consistency_table(result: StudyResult) -> str | None:
    """NEES (and NIS where exposed) per cell for the estimators that give a covariance."""
    has = result.metrics[result.metrics["metric"] == "nees_mean"]["estimator"].unique()
    if len(has) == 0:
        return None
    cols = [("nees_mean", "mean NEES"), ("nees_bound_lo", "95 % lo"), ("nees_bound_hi",
            "95 % hi"), ("nees_frac_above", "NEES > χ²₁(0.95)"), ("nis_mean", "mean NIS"),
            ("nis_dof_mean", "mean dof"), ("nis_bound_lo", "95 % lo"),
            ("nis_bound_hi", "95 % hi"), ("nis_frac_above", "NIS > χ²(0.95)")]
    vals = {m: _values(result, m) for m, _ in cols}
    lines = ["| cell | estimator | " + " | ".join(h for _, h in cols) + " |",
             "|---|---|" + "---:|" * len(cols)]
    for c in result.cells["cell"]:
        for n in has:
            row = [METRIC_INFO[m].format(vals[m].get((n, c), np.nan)) for m, _ in cols]
            lines.append(f"| {c} | {n} | " + " | ".join(row) + " |")
    return "\n".join(lines)


# --- findings in numbers --------------------------------------------------------------------
def findings(result: StudyResult) -> list[str]:
    """Sentences stating the main results in numbers."""
    rmse = result.metrics[(result.metrics["metric"] == "rmse_vy")
                          & np.isfinite(result.metrics["value"])]
    out: list[str] = []
    if rmse.empty:
        return ["No estimator produced a valid estimate in any cell."]
    mean = rmse.groupby("estimator")["value"].mean().sort_values()
    ranking = ", ".join(f"{n} {v:.3f} m/s" for n, v in mean.items())
    out.append(f"Mean RMSE of vy over the cells, best first: {ranking}.")
    best_cells = {}
    for c, g in rmse.groupby("cell"):
        best_cells[c] = g.loc[g["value"].idxmin(), "estimator"]
    counts = pd.Series(best_cells).value_counts()
    out.append("Best RMSE per cell: " + ", ".join(f"{n} in {k} of {len(best_cells)} cells"
                                                  for n, k in counts.items()) + ".")
    for n in mean.index:
        g = rmse[rmse["estimator"] == n]
        lo, hi = g.loc[g["value"].idxmin()], g.loc[g["value"].idxmax()]
        text = (f"**{n}**: best cell {lo['cell']} (RMSE {lo['value']:.3f} m/s), worst cell "
                f"{hi['cell']} ({hi['value']:.3f} m/s)")
        if not is_grid(result.cells):  # records: no speed x mu structure to summarise
            out.append(text + ".")
            continue
        spreads = []
        for s, gs in g.groupby("speed_kmh"):
            if gs["mu"].nunique() > 1:
                spreads.append(f"{gs['value'].max() - gs['value'].min():.3f} m/s at {s:g} km/h")
        if spreads:
            text += "; friction sensitivity (RMSE spread across μ): " + ", ".join(spreads)
        by_speed = g.groupby("speed_kmh")["value"].mean()
        if len(by_speed) > 1:
            text += "; mean RMSE by speed: " + ", ".join(
                f"{v:.3f} m/s at {s:g} km/h" for s, v in by_speed.items())
        out.append(text + ".")
    out += _excitation_findings(result)
    cost = result.metrics[result.metrics["metric"] == "us_per_step"].groupby("estimator")[
        "value"].median().dropna().sort_values()
    if len(cost):
        out.append("Median compute cost per 200 Hz step: " + ", ".join(
            f"{n} {v:.1f} µs" for n, v in cost.items()) + ".")
    nees = result.metrics[result.metrics["metric"] == "nees_mean"]
    for n, g in nees.groupby("estimator"):
        inside = ((g["value"] >= 0) & (g["value"] <= 1.0)).sum()
        out.append(f"{n}: mean NEES of vy {g['value'].median():.3g} (median over cells; "
                   f"consistent: 1), at or below 1 (conservative) in {inside} of {len(g)} "
                   "cells.")
    if len(result.failures):
        fails = result.failures.groupby("estimator")["cell"].count()
        out.append("Failed: " + ", ".join(f"{n} in {k} cell(s)" for n, k in fails.items())
                   + " (see Failures).")
    return out


def _excitation_findings(result: StudyResult) -> list[str]:
    """How large the true vy is per speed, and where estimators are no better than vy = 0."""
    out = []
    truth = result.truth.merge(result.cells[["cell", "speed_kmh"]], on="cell")
    t0 = truth.groupby("cell")["t"].transform("min")
    scored = truth[truth["t"] - t0 >= result.warmup.exclude_s - 1e-9]
    rms = scored.groupby("speed_kmh")["true_vy"].apply(lambda v: float(np.sqrt(np.mean(v**2))))
    if len(rms) and is_grid(result.cells):  # records have no speed grid to tabulate by
        out.append("RMS of the true vy over the scored samples, by speed: " + ", ".join(
            f"{v:.3f} m/s at {s:g} km/h" for s, v in rms.items()) + " (the normalised RMSE "
            "divides by this per cell).")
    nr = result.metrics[(result.metrics["metric"] == "nrmse_vy")
                        & (result.metrics["value"] >= 1.0)]
    if len(nr):
        parts = [f"{n} in {len(g)} ({', '.join(g['cell'])})" for n, g in nr.groupby("estimator")]
        out.append("Normalised RMSE ≥ 1, i.e. no better than estimating vy = 0: "
                   + "; ".join(parts) + ".")
    return out


# --- provenance ---------------------------------------------------------------------------
def _vehicle_text(vehicle: str | None) -> str:
    if not vehicle:
        return "not recorded"
    try:
        v = load_vehicle(vehicle)
    except Exception as exc:  # a log dataset may name a vehicle this toolkit lacks
        return f"{vehicle} ({type(exc).__name__}: {exc})"
    return (f"{v.name} ({vehicle}): mass {v.mass_kg:g} kg, yaw inertia {v.yaw_inertia_kgm2:g} "
            f"kg m², CoG {v.cog_to_front_axle_m:g} m behind the front axle and "
            f"{v.cog_to_rear_axle_m:g} m ahead of the rear, track {v.track_front_m:g} m, "
            f"CoG height {v.cog_height_m:g} m, steering ratio {v.steering_ratio:g}")


def _sensor_table(sensors: str | None) -> str:
    if not sensors:
        return "not recorded"
    try:
        spec = load_sensor_spec(sensors)
    except Exception as exc:
        return f"{sensors} ({type(exc).__name__}: {exc})"
    lines = [f"Sensor spec `{spec.name}` ({sensors}), output {spec.output_rate_hz:g} Hz:", "",
             "| channel | rate [Hz] | noise σ | resolution | offset σ | delay [s] |",
             "|---|---:|---:|---:|---:|---:|"]
    for name in CHANNEL_SPEC_FIELDS:
        ch = getattr(spec, name)
        lines.append(f"| {name} | {ch.rate_hz:g} | {ch.noise_std:g} | {ch.resolution:g} | "
                     f"{ch.offset_std:g} | {ch.delay_s:g} |")
    lines.append("")
    lines.append("(SI units of each channel: rad, 1, rad/s, m/s², m/s; see vehicle/channels.py.)")
    return "\n".join(lines)


def provenance_section(result: StudyResult, report_s: float) -> str:
    p = result.provenance
    st = result.stats
    m = p.get("machine", {})
    rows = [
        ("package version", p.get("package_version")),
        ("git commit", p.get("git_commit")),
        ("study file", f"{p.get('study', 'n/a')} (sha256 {p.get('study_sha256', 'n/a')})"),
        ("seeds", ", ".join(str(s) for s in p.get("seeds", [])) or "n/a"),
        ("dataset hash (sha256 of runs and samples)", p.get("dataset_hash")),
        ("dataset cache key", p.get("dataset_key", "n/a")),
        ("started", p.get("started")),
        ("wall time", f"{st.get('wall_s', np.nan) + report_s:.1f} s in all: simulation "
                      f"{st.get('simulate_s', 0.0):.1f} s "
                      f"({'simulated now' if st.get('simulated') else 'from cache'}), estimation "
                      f"{st.get('estimate_s', 0.0):.1f} s ({st.get('estimated', 0)} tasks run, "
                      f"{st.get('cached', 0)} from cache), report {report_s:.1f} s"),
        ("execution", p.get("execution")),
        ("machine", f"{m.get('host')}, {m.get('os')}, {m.get('cpu')}, {m.get('cpu_count')} "
                    f"CPUs, Python {m.get('python')}"),
    ]
    lines = ["| item | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in rows]
    attrs = p.get("dataset_attrs", {})
    vehicle = p.get("vehicle") or attrs.get("vehicle")
    sensors = p.get("sensors") or attrs.get("sensors")
    training = p.get("training_data")
    if training:
        lines += ["", f"Learned estimators' training data, against the reference training grid "
                  f"`{training['grid']}` simulated now with this study's vehicle and sensors "
                  f"(hash `{training['grid_hash'][:16]}…`):", ""]
        for name, t in sorted(training["estimators"].items()):
            by = t.get("by", "hash")
            how = {"fingerprint": "training-data fingerprint within tolerance",
                   "source hash": "bit-exact hash of one source"}.get(by, "bit-exact hash")
            verdict = (f"matches ({how}{'; ' + t['detail'] if t.get('detail') else ''})"
                       if t["matches"] else
                       "**DIFFERS: the checkpoint was trained on other data (another simulator "
                       "version, vehicle or sensor set)**"
                       + (f": {t['detail']}" if t.get("detail") else ""))
            lines.append(f"- {name}: trained on `{(t['trained_on'] or 'n/a')[:16]}…`, "
                         f"{verdict}")
    lines += ["", f"Vehicle: {_vehicle_text(vehicle)}.", "", _sensor_table(sensors),
              "", "Estimators (class, constructor parameters, and what the estimator reports "
              "about itself, e.g. a checkpoint hash):", "", "```json",
              json.dumps(p.get("estimators", {}), indent=2, sort_keys=True, default=str),
              "```"]
    return "\n".join(lines)


# --- the document -------------------------------------------------------------------------
#: Single-track fields shown in the report's parameter table (SI units, as in the files).
_VEHICLE_FIELDS = ("mass_kg", "yaw_inertia_kgm2", "cog_to_front_axle_m", "cog_to_rear_axle_m",
                   "steering_ratio", "cornering_stiffness_front_n_rad",
                   "cornering_stiffness_rear_n_rad", "peak_friction", "tyre_shape")


def estimator_vehicle_table(result: StudyResult) -> str | None:
    """One column per single-track set the estimators were given, one row per field.

    Read from each entry's declared vehicle files, as resolved for the cache identity (not
    parsed again).
    """
    sets: dict[str, Any] = {}
    users: dict[str, list[str]] = {}
    for e in result.estimators:
        for ref, fields in e.declared_files("vehicle").values():
            if not isinstance(fields, dict) or not all(f in fields for f in _VEHICLE_FIELDS):
                continue  # not a single-track set: the estimator's own kind of vehicle file
            key = str(ref) if isinstance(ref, str | Path) else f"{e.name} (given as an object)"
            sets[key] = fields
            users.setdefault(key, []).append(e.name)
    if not sets:
        return None
    keys = list(sets)
    lines = ["| field | " + " | ".join(f"`{Path(k).name}`" for k in keys) + " |",
             "|---|" + "---:|" * len(keys)]
    for f in _VEHICLE_FIELDS:
        lines.append(f"| {f} | " + " | ".join(f"{sets[k][f]:.6g}" for k in keys) + " |")
    lines.append("| used by | " + " | ".join(", ".join(users[k]) for k in keys) + " |")
    lines.append("| source | " + " | ".join(sets[k].get("source") or "(not stated)" for k in keys)
                 + " |")
    return "\n".join(lines)


#: Learned estimators whose leave-one-vehicle-out table the report shows (when one runs).
LOVO_ESTIMATORS = ("portable",)


def lovo_table(csv: str | Path | None = None) -> str | None:
    """The committed leave-one-vehicle-out table of the portable estimator (issue 11 item 3).

    It is read from ``estimators/learned/data/lovo.csv`` (written by
    ``python -m estimators.learned.lovo ... --out``, provenance in ``lovo.json`` beside it),
    not computed by the study: the twelve trainings take minutes of CPU. ``None`` when the
    file is missing.
    """
    if csv is None:
        csv = data_dir() / "lovo.csv"
    csv = Path(csv)
    if not csv.is_file():
        return None
    t = pd.read_csv(csv)
    meta_path = csv.with_suffix(".json")
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    lines = ["| held-out vehicle | test runs | same-vehicle RMSE [m/s] | other vehicles' model "
             "RMSE [m/s] | ratio | within 1.5x |", "|---|---|---|---|---|---|"]
    for r in t.itertuples():
        lines.append(f"| {r.vehicle} | {r.n_test_runs} | {r.rmse_same_m_s:.4f} | "
                     f"{r.rmse_cross_m_s:.4f} | {r.ratio:.2f} | "
                     f"{'yes' if r.ratio <= 1.5 else 'no'} |")
    ok = int((t["ratio"] <= 1.5).sum())
    head = (f"Each row: the held-out car's test runs (whole runs of its training data, never "
            f"seen by either model), scored with a model trained on that car's other runs "
            f"(same-vehicle) and one trained on the other {len(t) - 1} cars only. "
            f"{ok} of {len(t)} cars within 1.5x; median ratio {t['ratio'].median():.2f}.")
    models = meta.get("models") or {}
    if models:
        same = [m["same"]["n_train_used"] for m in models.values()]
        cross = [m["cross"]["n_train_used"] for m in models.values()]
        head += (f" The same-vehicle models learn from {min(same):,}-{max(same):,} training "
                 f"windows, the other-cars models from {min(cross):,}-{max(cross):,}, so a "
                 "ratio below 1 means more data from other cars beat less from the same car.")
    if meta.get("command"):
        head += f" From `{meta['command']}`."
    return head + "\n\n" + "\n".join(lines)


def render(result: StudyResult, figure_files: dict[str, Any], report_s: float = 0.0) -> str:
    """The markdown text of the report."""
    cells = result.cells
    names = [e.name for e in result.estimators]
    desc = result.provenance.get("study_description") or ""
    speeds, mus = _speeds_mus(cells)
    out = [f"# Lateral-velocity estimator study: {result.name}", ""]
    if desc:
        out += [desc, ""]
    if is_grid(cells):
        what = (f"{len(cells)} cells ({', '.join(f'{s:g}' for s in speeds)} km/h × μ "
                f"{', '.join(f'{m:g}' for m in mus)})")
    else:
        what = f"{len(cells)} records ({', '.join(str(c) for c in cells['cell'])})"
    out += [f"{what}, {len(names)} estimators "
            f"({', '.join(names)}), every estimator on the same sensor streams at 200 Hz.", "",
            f"**Warm-up policy:** {result.warmup.describe()}.", "",
            f"**Speed gate:** {result.scoring.describe()}.", ""]
    invalid = result.stats.get("cache_invalid") or []
    if invalid:
        out += [f"**Cache:** {len(invalid)} damaged cache entr{'y' if len(invalid) == 1 else 'ies'}"
                " found, discarded and recomputed:", ""] + [f"- `{w}`" for w in invalid] + [""]
    if result.skipped:
        out += ["Not run: " + "; ".join(f"{n}: {why}" for n, why in result.skipped.items())
                + ".", ""]
    out += ["## Findings", ""] + [f"- {f}" for f in findings(result)] + [""]
    out += ["## Summary tables", "",
            "One table per metric, as in `metrics.csv`; the best estimator of each cell (lowest "
            "value) is in bold. RMSE and MAE follow the reference's eqs. 9 and 10; the "
            "normalised RMSE divides by the RMS of the true vy; the estimated sideslip is "
            "atan2(vy, vx) with the estimator's own vx where it gives one, else the ESP's vx. "
            "Compute cost is the wall time of `run` per sample (µs), after an untimed warm-up "
            "call, in the process that ran the estimate, with the other workers busy beside it "
            "(for estimators that expose a NIS but whose `run` does not return it, `run` is "
            f"timed on the first {TIMED_SAMPLES} samples and the estimate comes from the "
            "`step` loop; the classical filters' compiled `run` returns it); an "
            "estimate taken from the cache keeps the time of the run that made it.", ""]
    for metric in TABLE_METRICS:
        info = METRIC_INFO[metric]
        out += [f"### {info.label} [{info.unit}]", "", metric_table(result, metric), ""]
    if any(getattr(e, "oracle", False) for e in result.estimators):
        out += [ORACLE_NOTE, ""]
    vehicles = estimator_vehicle_table(result)
    if vehicles:
        out += ["### The model-based estimators' vehicle parameters", "",
                "Each single-track set given to an estimator (`vehicle`), with its source: "
                "identified from data, or the oracle derived from the truth plant.", "",
                vehicles, ""]
    cons = consistency_table(result)
    if cons:
        out += ["### Consistency (estimators with a covariance)", "",
                "NEES of vy (1 degree of freedom; consistent: 1) and NIS (degrees of freedom = "
                "channels measured; consistent: their number). The bounds are the 95 % "
                "chi-square interval of the time average assuming independent samples; "
                "successive samples are correlated, so they are narrow: read them with the "
                "fraction of samples above the per-sample 95 % point (consistent: about 0.05).",
                "", cons, ""]
    if any(n in LOVO_ESTIMATORS for n in names):
        lovo = lovo_table()
        if lovo:
            out += ["### Cross-vehicle evaluation of `portable` (leave one vehicle out)", "",
                    lovo, ""]
    out += ["## Figures", ""]
    for title, path in figure_files.get("vy", []):
        out += [f"![{title}]({path})", ""]
    for key, title in (("rmse", "RMSE by cell and estimator"), ("mae", "MAE by cell and "
                       "estimator"), ("nrmse", "Normalised RMSE")):
        if key in figure_files:
            out += [f"![{title}]({figure_files[key]})", ""]
    out += limit_section(result, figure_files.get("limit", []))
    if len(result.failures):
        out += ["## Failures", "", "| estimator | cell | error |", "|---|---|---|"]
        for e, c, err in zip(result.failures["estimator"], result.failures["cell"],
                             result.failures["error"], strict=True):
            out.append(f"| {e} | {c} | {str(err).replace('|', '/')} |")
        out.append("")
    out += ["## Outputs", "",
            "- `metrics.csv`, `metrics.parquet`: the tidy table (estimator, cell, speed_kmh, mu, "
            "metric, unit, value, error).",
            "- `estimates.parquet`: every estimate (estimator, cell, t and the outputs).", ""]
    out += ["## Provenance", "", provenance_section(result, report_s), ""]
    return "\n".join(out)


def write_report(result: StudyResult, out_dir: str | Path,
                 progress: ProgressHook | None = None, workers: int | None = None) -> Path:
    """Write ``report.md`` and its figures into ``out_dir``.

    Parameters
    ----------
    result : StudyResult
        What :func:`study.runner.run_study` or :func:`study.runner.run_on_dataset` returned.
    out_dir : path
        Output folder (``report.md``, ``figures/``).
    progress : ProgressHook, optional
        Progress reporting (stage ``report``).
    workers : int, optional
        Local processes drawing the figures (default: CPU cores; 1: in this process).

    Returns
    -------
    Path
        The report file.
    """
    t0 = time.perf_counter()
    progress = progress or NullProgress()
    out = Path(out_dir)
    fig_dir = out / "figures"
    plan = figures.plan(result)
    progress.start("report", len(plan) + 1)
    files: dict[str, Any] = {"vy": [None] * sum(1 for p in plan if p[0] == "vy")}

    def on_done(i: int, path: Path) -> None:
        kind, _, _, title = plan[i]
        rel = Path(path).relative_to(out).as_posix()
        if kind == "vy":
            files["vy"][i] = (title, rel)  # the vy figures come first in the plan
        else:
            files[kind] = rel
        progress.advance("report")

    execute.run_tasks(figures.draw,
                      [(kind, arg, result, fig_dir / name) for kind, arg, name, _ in plan],
                      on_done, workers=workers)
    files["limit"] = [(f"At the limit: {cell}", Path(limit_figures.draw(
        result, cell, fig_dir / name)).relative_to(out).as_posix())
        for cell, name in limit_figures.plan(result)]
    text = render(result, files, report_s=time.perf_counter() - t0)
    path = write_text_atomic(text, out / "report.md")
    progress.advance("report")
    return path
