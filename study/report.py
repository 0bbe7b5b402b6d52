"""The markdown report of a study: who wins where, findings in words, figures, provenance.

:func:`write_report` writes three files into the output folder, beside the data outputs of
:func:`study.outputs.write_outputs`:

* ``report.md`` (at most a few hundred lines): first one table, estimators x regime (all
  cells, low speed, linear range, near the limit, each friction value; :func:`regimes`) with
  the winner of each column, then the normalised-RMSE heat map and at most
  :data:`MAX_FINDINGS` findings, then the time figures and a short provenance;
* ``appendix.md``: the per-metric tables (every number of ``metrics.csv`` in its format, the
  best of each cell in bold), consistency, per-estimator detail, the bar figures, the
  estimators' parameters;
* ``timings.md``: what differs from run to run (compute cost per step, wall time, start time,
  machine, commit). It is not committed (``reports/.gitignore``), so ``report.md`` and
  ``appendix.md`` are the same bytes on every run of the same code and data.

Display units (deg, km/h, µs) appear only here.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from estimators.learned.checkpoint import data_dir
from study import execute, figures, limit_figures
from study.cache import write_text_atomic
from study.figures import is_grid, ordered_cells, ranking
from study.limit_report import section as limit_section
from study.metrics import METRIC_INFO
from study.outputs import TIMING_METRICS, TIMINGS_CSV, TIMINGS_MD
from study.result import NullProgress, ProgressHook, StudyResult
from study.training_data import DATASETS_DIR
from vehicle.params import GRAVITY_M_S2, load_vehicle
from vehicle.sensors import CHANNEL_SPEC_FIELDS, load_sensor_spec

#: Metrics with one table each in the appendix (rows mu, columns speed), in order.
TABLE_METRICS = ("rmse_vy", "mae_vy", "max_abs_error_vy", "rmse_sideslip_deg", "nrmse_vy")
#: The metric of the first table (who wins where).
RANK_METRIC = "rmse_vy"
FAILED = "FAILED"
#: The second file of the report (per-metric tables and per-estimator detail).
APPENDIX = "appendix.md"
#: Most findings the report states.
MAX_FINDINGS = 10
#: Regimes of the first table (the thresholds are stated in the report). Low speed: the cells
#: at or below this speed [km/h].
LOW_SPEED_MAX_KMH = 30.0
#: Friction use (peak |ay| / (mu g) of the truth) below which a cell above low speed is in the
#: tyres' linear range, and at or above which it is near the limit [1].
LINEAR_USE_MAX = 0.5
LIMIT_USE_MIN = 0.9
#: Records (logs) with a column of their own in the first table; more are in "all" only.
MAX_RECORD_COLUMNS = 8


def _values(result: StudyResult, metric: str) -> dict[tuple[str, str], float]:
    m = result.metrics[result.metrics["metric"] == metric]
    return {(e, c): v for e, c, v in zip(m["estimator"], m["cell"], m["value"], strict=True)}


def _failed(result: StudyResult) -> set[tuple[str, str]]:
    return set(zip(result.failures["estimator"], result.failures["cell"], strict=True))


def _oracles(result: StudyResult) -> set[str]:
    return {e.name for e in result.estimators if getattr(e, "oracle", False)}


def _best(values: dict[tuple[str, str], float], names: list[str], cell: str) -> str | None:
    finite = [(values[(n, cell)], n) for n in names
              if (n, cell) in values and np.isfinite(values[(n, cell)])]
    return min(finite)[1] if len(finite) > 1 else None


def labels(result: StudyResult) -> dict[str, str]:
    """Estimator name -> how the report shows it (oracles marked)."""
    return {e.name: f"{e.name} {ORACLE_MARK}" if getattr(e, "oracle", False) else e.name
            for e in result.estimators}


def metric_table(result: StudyResult, metric: str) -> str:
    """One metric as a markdown table: rows mu (and estimator), columns speed; best in bold."""
    info = METRIC_INFO[metric]
    names = ranking(result)
    label = labels(result)
    values = _values(result, metric)
    failed = _failed(result)
    cells = result.cells

    def entry(name: str, cell: str, best: str | None) -> str:
        if (name, cell) in failed:
            return FAILED
        v = values.get((name, cell), np.nan)
        text = info.format(v)
        return f"**{text}**" if name == best and info.lower_is_better else text

    lines = [f"<!-- metric: {metric} -->"]
    if is_grid(cells):
        speeds, mus = sorted(cells["speed_kmh"].unique()), sorted(cells["mu"].unique())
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


# --- regimes and the first table --------------------------------------------------------------
@dataclass(frozen=True)
class Regime:
    """A column of the first table: a set of cells and what selects them.

    Attributes
    ----------
    label : str
        Column heading.
    cells : tuple of str
        The cells whose mean the column shows.
    kind : str
        ``all``, ``speed``, ``linear``, ``limit``, ``mu`` or ``record``.
    """

    label: str
    cells: tuple[str, ...]
    kind: str


def friction_use(result: StudyResult) -> dict[str, float]:
    """Peak friction use of the truth per cell: max |ay| / (mu g) over the scored samples.

    ``ay = dvy/dt + yaw rate * vx`` (planar lateral acceleration of the CoG) from the truth's
    ``true_vy``, ``true_yaw_rate`` and speed; the scored samples are those after the warm-up
    and above the speed gate. NaN where the truth lacks the yaw rate or the cell's mu.

    Returns
    -------
    dict
        Cell name -> friction use [1] (1: the tyres' peak grip, on a flat road).
    """
    out = {str(c): np.nan for c in result.cells["cell"]}
    truth = result.truth
    if "true_yaw_rate" not in truth.columns:
        return out
    mus = dict(zip(result.cells["cell"], result.cells["mu"], strict=True))
    for cell, g in truth.groupby("cell", sort=False):
        mu = float(mus.get(cell, np.nan))
        t = g["t"].to_numpy(dtype=float)
        if not (np.isfinite(mu) and mu > 0) or len(t) < 3:
            continue
        speed = g["speed"].to_numpy(dtype=float)
        ay = np.gradient(g["true_vy"].to_numpy(dtype=float), t) + (
            g["true_yaw_rate"].to_numpy(dtype=float) * speed)
        scored = (t - t[0] >= result.warmup.exclude_s - 1e-9) & (
            speed >= result.scoring.min_speed_m_s) & np.isfinite(ay)
        if scored.any():
            out[str(cell)] = float(np.max(np.abs(ay[scored]))) / (mu * GRAVITY_M_S2)
    return out


def regimes(result: StudyResult) -> list[Regime]:
    """The columns of the first table; a regime without cells is left out.

    On a speed x mu grid: every cell; low speed (<= :data:`LOW_SPEED_MAX_KMH`); linear range
    (above low speed, friction use < :data:`LINEAR_USE_MAX`); near the limit (friction use >=
    :data:`LIMIT_USE_MIN`); each friction value. Records (logs): every record, then each of
    the first :data:`MAX_RECORD_COLUMNS`.
    """
    cells = ordered_cells(result)
    names = [str(c) for c in cells["cell"]]
    if not is_grid(result.cells):
        return [Regime(f"all {len(names)} records", tuple(names), "all")] + [
            Regime(c, (c,), "record") for c in names[:MAX_RECORD_COLUMNS]]
    use = friction_use(result)
    speed = dict(zip(names, cells["speed_kmh"], strict=True))
    low = tuple(c for c in names if speed[c] <= LOW_SPEED_MAX_KMH)
    linear = tuple(c for c in names if speed[c] > LOW_SPEED_MAX_KMH and use[c] < LINEAR_USE_MAX)
    limit = tuple(c for c in names if use[c] >= LIMIT_USE_MIN)
    out = [Regime(f"all {len(names)} cells", tuple(names), "all"),
           Regime("low speed", low, "speed"), Regime("linear range", linear, "linear"),
           Regime("near the limit", limit, "limit")]
    for mu in sorted(cells["mu"].unique()):
        out.append(Regime(f"μ {mu:g}", tuple(c for c, m in zip(names, cells["mu"], strict=True)
                                              if m == mu), "mu"))
    return [r for r in out if r.cells]


def regime_means(result: StudyResult, regs: list[Regime],
                 metric: str = RANK_METRIC) -> pd.DataFrame:
    """Mean of ``metric`` over each regime's cells: rows estimators (ranked), columns regimes.

    NaN where the estimator failed (or has no value) in one of the regime's cells.
    """
    values = _values(result, metric)
    for pair in _failed(result):
        values[pair] = np.nan
    names = ranking(result)
    return pd.DataFrame(
        {r.label: [float(np.mean([values.get((n, c), np.nan) for c in r.cells]))
                   for n in names] for r in regs}, index=names)


def _winner(col: pd.Series, oracles: set[str]) -> str | None:
    """Lowest finite value of a column; oracles only where nothing else has a value."""
    fin = col[np.isfinite(col)]
    real = fin[[n not in oracles for n in fin.index]]
    pick = real if len(real) else fin
    return str(pick.idxmin()) if len(pick) else None


def winners_table(result: StudyResult, regs: list[Regime]) -> str:
    """The first table: estimators x regime, mean RMSE of vy, the winner of each column."""
    info = METRIC_INFO[RANK_METRIC]
    means = regime_means(result, regs)
    oracles = _oracles(result)
    label = labels(result)
    failed = _failed(result)
    win = {r.label: _winner(means[r.label], oracles) for r in regs}
    head = "| estimator | " + " | ".join(r.label for r in regs) + " |"
    lines = [head, "|---|" + "---:|" * len(regs)]
    for n in means.index:
        row = []
        for r in regs:
            v = means.at[n, r.label]
            if any((n, c) in failed for c in r.cells):
                row.append(FAILED)
            else:
                text = info.format(v)
                row.append(f"**{text}**" if win[r.label] == n else text)
        lines.append(f"| {label[n]} | " + " | ".join(row) + " |")
    lines.append("| **winner** | " + " | ".join(f"**{win[r.label]}**" if win[r.label] else "—"
                                                 for r in regs) + " |")
    return "\n".join(lines)


def regime_definitions(result: StudyResult, regs: list[Regime]) -> str:
    """The sentence that says which cells each regime holds and why."""
    if not is_grid(result.cells):
        return f"Columns: all records, then each record (at most {MAX_RECORD_COLUMNS})."
    use = friction_use(result)
    parts = []
    for r in regs:
        listed = ", ".join(f"{c} ({use[c]:.2f})" if np.isfinite(use[c]) else c for c in r.cells)
        if r.kind == "speed":
            parts.append(f"*low speed*: at or below {LOW_SPEED_MAX_KMH:g} km/h ({listed})")
        elif r.kind == "linear":
            parts.append(f"*linear range*: above {LOW_SPEED_MAX_KMH:g} km/h with friction use "
                         f"below {LINEAR_USE_MAX:g} ({listed})")
        elif r.kind == "limit":
            parts.append(f"*near the limit*: friction use at or above {LIMIT_USE_MIN:g} "
                         f"({listed})")
    in_some = {c for r in regs if r.kind in ("speed", "linear", "limit") for c in r.cells}
    rest = [c for c in ordered_cells(result)["cell"] if c not in in_some]
    text = ("Regimes, from each cell's truth: *friction use* is the peak of |ay| / (μ g) over "
            "the scored samples, with ay = dvy/dt + yaw rate × vx (in brackets); "
            + "; ".join(parts) + "; *μ X*: every cell on that friction.")
    if rest:
        text += (" In none of low speed, linear range and near the limit: "
                 + ", ".join(f"{c} ({use[c]:.2f})" if np.isfinite(use[c]) else c for c in rest)
                 + ".")
    return text


# --- findings in words ---------------------------------------------------------------------------
def _fmt(v: float) -> str:
    return METRIC_INFO[RANK_METRIC].format(v)


def _ranked(col: pd.Series, oracles: set[str]) -> list[tuple[str, float]]:
    fin = col[np.isfinite(col)]
    return [(str(n), float(v)) for n, v in fin.sort_values(kind="stable").items()
            if n not in oracles]


def findings(result: StudyResult) -> list[str]:
    """At most :data:`MAX_FINDINGS` sentences that state the main results in numbers.

    Oracle variants take part only where the finding is about them.
    """
    rm = result.metrics[(result.metrics["metric"] == RANK_METRIC)
                        & np.isfinite(result.metrics["value"])]
    if rm.empty:
        return ["No estimator produced a valid estimate in any cell."]
    regs = regimes(result)
    means = regime_means(result, regs)
    oracles = _oracles(result)
    out: list[str] = []
    everything = regs[0]
    overall = _ranked(means[everything.label], oracles)
    if overall:
        best_cells = {}
        for c, g in rm[~rm["estimator"].isin(oracles)].groupby("cell"):
            best_cells[c] = g.loc[g["value"].idxmin(), "estimator"]
        counts = pd.Series(best_cells).value_counts()
        top = ", ".join(f"{n} {_fmt(v)}" for n, v in overall[1:3])
        out.append(f"Over {everything.label}, **{overall[0][0]}** has the lowest mean RMSE of "
                   f"vy ({_fmt(overall[0][1])} m/s)" + (f", then {top}" if top else "")
                   + "; the best of each cell: " + ", ".join(
                       f"{n} in {k}" for n, k in counts.items()) + f" of {len(best_cells)}.")
    words = {"speed": "At low speed", "linear": "In the linear range",
             "limit": "Near the limit"}
    by_kind = {r.kind: r for r in regs}
    for kind, lead in words.items():
        r = by_kind.get(kind)
        if r is None:
            continue
        ranked = _ranked(means[r.label], oracles)
        if not ranked:
            continue
        text = (f"{lead} ({', '.join(r.cells)}), **{ranked[0][0]}** is best "
                f"({_fmt(ranked[0][1])} m/s)")
        if len(ranked) > 1:
            text += f", then {ranked[1][0]} ({_fmt(ranked[1][1])})"
        if len(ranked) > 2:
            text += f"; the worst is {ranked[-1][0]} ({_fmt(ranked[-1][1])})"
        lin = by_kind.get("linear")
        if kind == "limit" and lin is not None:
            base = _ranked(means[lin.label], oracles)
            if base and base[0][1] > 0:
                text += (f"; the best error there is {ranked[0][1] / base[0][1]:.0f} times the "
                         "linear range's best")
        out.append(text + ".")
    mus = [r for r in regs if r.kind == "mu"]
    if len(mus) > 1:
        parts = []
        for r in mus:
            ranked = _ranked(means[r.label], oracles)
            if ranked:
                parts.append(f"{r.label}: {ranked[0][0]} {_fmt(ranked[0][1])}")
        out.append("Best per friction value (mean RMSE over its cells, m/s): "
                   + "; ".join(parts) + ".")
    fam = _family_finding(means[everything.label], oracles)
    if fam:
        out.append(fam)
    ora = _oracle_finding(result, means[everything.label])
    if ora:
        out.append(ora)
    truth = _truth_finding(result, means[everything.label])
    if truth:
        out.append(truth)
    zero = _zero_finding(result)
    if zero:
        out.append(zero)
    nees = _consistency_finding(result)
    if nees:
        out.append(nees)
    if len(result.failures):
        fails = result.failures.groupby("estimator")["cell"].count()
        out.append("Failed: " + ", ".join(f"{n} in {k} cell(s)" for n, k in fails.items())
                   + " (see Failures).")
    return out[:MAX_FINDINGS]


def _family_finding(overall: pd.Series, oracles: set[str]) -> str | None:
    best: dict[str, tuple[str, float]] = {}
    for n, v in _ranked(overall, oracles):
        best.setdefault(figures.family(n), (n, v))
    if len(best) < 2:
        return None
    return ("Best of each family (mean RMSE over all cells, m/s): " + "; ".join(
        f"{f} {n} {_fmt(v)}" for f, (n, v) in best.items()) + ".")


def _oracle_finding(result: StudyResult, overall: pd.Series) -> str | None:
    """How far the oracle variants are from the same estimator on the study's parameters."""
    plain = [e for e in result.estimators if not getattr(e, "oracle", False)]
    gaps = []
    for e in result.estimators:
        if not getattr(e, "oracle", False) or getattr(e, "cell_params", None):
            continue  # a variant told the cell's truth has its own finding
        base = [p for p in plain if p.cls is e.cls and e.name.startswith(p.name)]
        if not base:
            continue
        a, b = overall.get(e.name, np.nan), overall.get(base[0].name, np.nan)
        if np.isfinite(a) and np.isfinite(b):
            gaps.append((abs(a - b), e.name, base[0].name, a, b))
    if not gaps:
        return None
    d, o, p, a, b = max(gaps)
    return (f"Given the plant's own parameters ({ORACLE_MARK}), the {len(gaps)} oracle "
            f"variants are within {_fmt(d)} m/s of the same estimator on the study's "
            f"parameters (mean RMSE over all cells; largest gap {o} {_fmt(a)} against {p} "
            f"{_fmt(b)}).")


def _truth_oracles(result: StudyResult) -> list[Any]:
    return [e for e in result.estimators if getattr(e, "cell_params", None)]


def _truth_finding(result: StudyResult, overall: pd.Series) -> str | None:
    """Each variant told the cells' truth against the same estimator on the study's
    parameters and that estimator's own variants (e.g. ``ekf`` and ``ekf_mu``)."""
    plain = [e for e in result.estimators if not getattr(e, "oracle", False)]
    parts = []
    for e in _truth_oracles(result):
        base = [p for p in plain if p.cls is e.cls and e.name.startswith(p.name)]
        if not base or not np.isfinite(overall.get(e.name, np.nan)):
            continue
        others = [base[0], *(p for p in plain if p.name.startswith(base[0].name + "_"))]
        told = ", ".join(f"{p} = the cell's {q}" for p, q in e.cell_params.items())
        vs = " and ".join(f"{p.name} {_fmt(overall.get(p.name, np.nan))}" for p in others)
        parts.append(f"{e.name} {ORACLE_MARK} ({told}) {_fmt(overall[e.name])} against {vs}")
    if not parts:
        return None
    return ("Told each cell's truth, the bound of an estimator that must estimate it (mean "
            "RMSE over all cells, m/s): " + "; ".join(parts) + ".")


def truth_note(result: StudyResult) -> str | None:
    """The footnote of the variants told each cell's truth (``cell_params``), naming the
    cells whose road has no single friction (the value given there is the initial one)."""
    from study.tasks import CELL_QUANTITIES  # the one wording of each quantity

    told = _truth_oracles(result)
    if not told:
        return None
    what = "; ".join(
        f"{e.name}: " + ", ".join(f"`{p}` = {CELL_QUANTITIES[q]}" for p, q in e.cell_params.items())
        for e in told)
    cells = result.cells
    mixed = np.zeros(len(cells), dtype=bool)
    for col in ("road_mu_step_to", "road_mu_right"):  # Road.as_row columns
        if col in cells.columns:
            mixed |= cells[col].notna().to_numpy()
    where = [str(c) for c in cells["cell"][mixed]]
    tail = (f" Cells whose friction is not one value ({', '.join(where)}): the variant is "
            "given the friction before the step (under the left wheels on split friction), "
            "so it is no bound there." if where else "")
    return (f"{ORACLE_MARK} oracle told each cell's truth, never available to a real "
            f"estimator; the bound of one that must estimate it. {what}.{tail}")


def _plain_oracles(result: StudyResult) -> bool:
    return any(getattr(e, "oracle", False) and not getattr(e, "cell_params", None)
               for e in result.estimators)


def _oracle_notes(result: StudyResult) -> list[str]:
    """The oracle footnotes that apply to ``result``'s estimators, each followed by a blank."""
    out = [ORACLE_NOTE, ""] if _plain_oracles(result) else []
    note = truth_note(result)
    return out + ([note, ""] if note else [])


def _zero_finding(result: StudyResult) -> str | None:
    """Cells where no estimator beats estimating vy = 0, with the truth's RMS there."""
    nr = result.metrics[(result.metrics["metric"] == "nrmse_vy")
                        & np.isfinite(result.metrics["value"])]
    if nr.empty:
        return None
    best = nr.groupby("cell")["value"].min()
    hopeless = [c for c in ordered_cells(result)["cell"] if best.get(c, 0.0) >= 1.0]
    worse = nr[nr["value"] >= 1.0].groupby("estimator")["cell"].count().sort_values(
        ascending=False, kind="stable")
    if not hopeless and worse.empty:
        return None
    text = ""
    if hopeless:
        truth = result.truth
        t0 = truth.groupby("cell")["t"].transform("min")
        scored = truth[(truth["t"] - t0 >= result.warmup.exclude_s - 1e-9)
                       & truth["cell"].isin(hopeless)]
        rms = float(np.sqrt(np.mean(scored["true_vy"].to_numpy() ** 2))) if len(scored) else \
            np.nan
        text = (f"In {len(hopeless)} cell(s) ({', '.join(hopeless)}) no estimator beats "
                f"estimating vy = 0 (normalised RMSE >= 1 for all): the true vy there has an "
                f"RMS of only {rms:.3f} m/s. ")
    if not worse.empty:
        text += ("Normalised RMSE >= 1 (no better than vy = 0) in the most cells: " + ", ".join(
            f"{n} {k} of {len(best)}" for n, k in worse.head(4).items()) + ".")
    return text.strip()


def _consistency_finding(result: StudyResult) -> str | None:
    nees = result.metrics[(result.metrics["metric"] == "nees_mean")
                          & np.isfinite(result.metrics["value"])]
    if nees.empty:
        return None
    med = nees.groupby("estimator")["value"].median()
    closest = med.index[np.argmin(np.abs(np.log(med.clip(lower=1e-12)).to_numpy()))]
    over = med[med > 2].sort_values(kind="stable")
    under = med[med < 0.5].sort_values(kind="stable")
    text = (f"Consistency of the estimators with a variance ({len(med)}; mean NEES of vy, "
            f"median over cells; consistent: 1): closest is {closest} ({med[closest]:.3g})")
    if len(over) > 3:
        text += (f"; overconfident (> 2) {len(over)}, from {over.index[0]} ({over.iloc[0]:.3g}) "
                 f"to {over.index[-1]} ({over.iloc[-1]:.3g})")
    elif len(over):
        text += "; overconfident (> 2) " + ", ".join(f"{n} ({v:.3g})" for n, v in over.items())
    if len(under):
        text += "; conservative (< 0.5) " + ", ".join(f"{n} ({v:.3g})" for n, v in under.items())
    return text + "."


def estimator_details(result: StudyResult) -> list[str]:
    """One sentence per estimator: best and worst cell, friction sensitivity, by speed."""
    rmse = result.metrics[(result.metrics["metric"] == RANK_METRIC)
                          & np.isfinite(result.metrics["value"])]
    out = []
    for n in ranking(result):
        g = rmse[rmse["estimator"] == n]
        if g.empty:
            out.append(f"**{n}**: no valid estimate.")
            continue
        lo, hi = g.loc[g["value"].idxmin()], g.loc[g["value"].idxmax()]
        text = (f"**{n}** ({figures.family(n)}): best cell {lo['cell']} (RMSE "
                f"{lo['value']:.3f} m/s), worst cell {hi['cell']} ({hi['value']:.3f} m/s)")
        if is_grid(result.cells):
            spreads = [f"{gs['value'].max() - gs['value'].min():.3f} m/s at {s:g} km/h"
                       for s, gs in g.groupby("speed_kmh") if gs["mu"].nunique() > 1]
            if spreads:
                text += "; friction sensitivity (RMSE spread across μ): " + ", ".join(spreads)
            by_speed = g.groupby("speed_kmh")["value"].mean()
            if len(by_speed) > 1:
                text += "; mean RMSE by speed: " + ", ".join(
                    f"{v:.3f} m/s at {s:g} km/h" for s, v in by_speed.items())
        out.append(text + ".")
    return out


def consistency_table(result: StudyResult) -> str | None:
    """NEES (and NIS where exposed) per cell for the estimators that give a covariance."""
    has = [n for n in ranking(result) if n in set(
        result.metrics[result.metrics["metric"] == "nees_mean"]["estimator"])]
    if not has:
        return None
    cols = [("nees_mean", "mean NEES"), ("nees_bound_lo", "95 % lo"), ("nees_bound_hi",
            "95 % hi"), ("nees_frac_above", "NEES > χ²₁(0.95)"), ("nis_mean", "mean NIS"),
            ("nis_dof_mean", "mean dof"), ("nis_bound_lo", "95 % lo"),
            ("nis_bound_hi", "95 % hi"), ("nis_frac_above", "NIS > χ²(0.95)")]
    vals = {m: _values(result, m) for m, _ in cols}
    lines = ["| cell | estimator | " + " | ".join(h for _, h in cols) + " |",
             "|---|---|" + "---:|" * len(cols)]
    for c in ordered_cells(result)["cell"]:
        for n in has:
            row = [METRIC_INFO[m].format(vals[m].get((n, c), np.nan)) for m, _ in cols]
            lines.append(f"| {c} | {n} | " + " | ".join(row) + " |")
    return "\n".join(lines)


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


def design_campaigns(estimator_info: Any) -> list[str]:
    """The shipped data campaigns a checkpoint was trained on, if it names only such.

    A checkpoint whose every training source names a data campaign shipped in
    ``study/datasets`` (e.g. the portable estimator's ``fleet_train``) was trained on other
    data than the study's grid by design; ``[]`` for any other checkpoint.
    """
    prov = estimator_info.get("provenance") if isinstance(estimator_info, dict) else None
    sources = (prov or {}).get("training_sources") or []
    names = [s.get("what") for s in sources if isinstance(s, dict)]
    if not names or not all(isinstance(n, str) and "/" not in n and n
                            and (DATASETS_DIR / f"{n}.toml").is_file() for n in names):
        return []
    return list(dict.fromkeys(names))


def _training_lines(p: dict[str, Any]) -> list[str]:
    training = p.get("training_data")
    if not training:
        return []
    lines = [f"Learned estimators' training data, against the reference training grid "
             f"`{training['grid']}` simulated now with this study's vehicle and sensors "
             f"(hash `{training['grid_hash'][:16]}…`):", ""]
    info = p.get("estimators", {})
    for name, t in sorted(training["estimators"].items()):
        detail = f"; {t['detail']}" if t.get("detail") else ""
        design = design_campaigns(info.get(name))
        if t["matches"]:
            by = t.get("by", "hash")
            how = {"fingerprint": "training-data fingerprint within tolerance",
                   "source hash": "bit-exact hash of one source",
                   "hash": "bit-exact hash"}.get(by, f"bit-exact {by}")
            verdict = f"matches ({how}{detail})"
        elif design:
            n_src = len((info.get(name) or {}).get("provenance", {}).get("training_sources"))
            lines.append(f"- {name}: trained on {', '.join(design)} (by design: not the study's "
                         f"grid): {n_src} dataset(s), `{(t['trained_on'] or 'n/a')[:16]}…`")
            continue
        else:
            verdict = ("**DIFFERS: the checkpoint was trained on other data (another simulator "
                       "version, vehicle or sensor set)**"
                       + (f": {t['detail']}" if t.get("detail") else ""))
        lines.append(f"- {name}: trained on `{(t['trained_on'] or 'n/a')[:16]}…`, {verdict}")
    return lines


def provenance_section(result: StudyResult) -> str:
    """What the numbers come from: versions, study file, seeds, data, vehicle, sensors.

    Only what is the same on every run of the same code and data; the start time, wall time,
    machine and commit are in ``timings.md`` (:func:`timings_text`).
    """
    p = result.provenance
    rows = [
        ("package version", p.get("package_version")),
        ("study file", f"{p.get('study', 'n/a')} (sha256 {p.get('study_sha256', 'n/a')})"),
        ("seeds", ", ".join(str(s) for s in p.get("seeds", [])) or "n/a"),
        ("dataset hash (sha256 of runs and samples)", p.get("dataset_hash")),
        ("dataset cache key", p.get("dataset_key", "n/a")),
    ]
    for name, cells in (p.get("cell_params") or {}).items():
        by: dict[tuple[str, Any], list[str]] = {}
        for cell, values in cells.items():
            for param, value in values.items():
                by.setdefault((param, value), []).append(str(cell))
        rows.append((f"{name} {ORACLE_MARK}: each cell's value",
                     "; ".join(f"`{k}` = {v:g} in {', '.join(c)}" for (k, v), c in by.items())))
    lines = ["| item | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in rows]
    attrs = p.get("dataset_attrs", {})
    vehicle = p.get("vehicle") or attrs.get("vehicle")
    sensors = p.get("sensors") or attrs.get("sensors")
    training = _training_lines(p)
    if training:
        lines += [""] + training
    lines += ["", f"Vehicle: {_vehicle_text(vehicle)}.", "", _sensor_table(sensors)]
    return "\n".join(lines)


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


# --- the documents --------------------------------------------------------------------------------
def _what(result: StudyResult) -> str:
    cells = result.cells
    names = [e.name for e in result.estimators]
    if is_grid(cells):
        speeds, mus = sorted(cells["speed_kmh"].unique()), sorted(cells["mu"].unique())
        what = (f"{len(cells)} cells ({', '.join(f'{s:g}' for s in speeds)} km/h × μ "
                f"{', '.join(f'{m:g}' for m in mus)})")
    else:
        what = f"{len(cells)} records ({', '.join(str(c) for c in cells['cell'])})"
    return (f"{what}, {len(names)} estimators, every estimator on the same sensor streams at "
            "200 Hz.")


def _figure_link(files: dict[str, Any], key: str, title: str) -> list[str]:
    return [f"![{title}]({files[key]})", ""] if key in files else []


def render(result: StudyResult, figure_files: dict[str, Any]) -> str:
    """The markdown text of ``report.md``."""
    desc = result.provenance.get("study_description") or ""
    out = [f"# Lateral-velocity estimator study: {result.name}", ""]
    if desc:
        out += [desc, ""]
    regs = regimes(result)
    out += ["## Who wins where", "",
            _what(result), "",
            "Mean RMSE of vy [m/s] over the cells of each column; the winner of each column in "
            "bold and in the last row"
            + (f" (oracles {ORACLE_MARK} are shown but not ranked)" if _oracles(result) else "")
            + ". Rows: best overall first.", "",
            winners_table(result, regs), "", regime_definitions(result, regs), ""]
    out += _oracle_notes(result)
    out += _figure_link(figure_files, "nrmse", "Normalised RMSE of vy per estimator and cell "
                        "(1: no better than vy = 0)")
    out += ["## Findings", ""] + [f"{i}. {f}" for i, f in enumerate(findings(result), 1)] + [""]
    out += [f"**Scored samples:** {result.warmup.describe()}; {result.scoring.describe()}.", ""]
    invalid = result.stats.get("cache_invalid") or []
    if invalid:
        out += [f"**Cache:** {len(invalid)} damaged cache entr{'y' if len(invalid) == 1 else 'ies'}"
                " found, discarded and recomputed:", ""] + [f"- `{w}`" for w in invalid] + [""]
    if result.skipped:
        out += ["Not run: " + "; ".join(f"{n}: {why}" for n, why in result.skipped.items())
                + ".", ""]
    if len(result.failures):
        out += ["## Failures", "", "| estimator | cell | error |", "|---|---|---|"]
        for e, c, err in zip(result.failures["estimator"], result.failures["cell"],
                             result.failures["error"], strict=True):
            out.append(f"| {e} | {c} | {str(err).replace('|', '/')} |")
        out.append("")
    out += ["## Time histories", "",
            "One row of panels per estimator family, one colour per estimator in every figure "
            "(a variant such as an oracle: its estimator's colour, dashed), the truth black.",
            ""]
    for title, path in figure_files.get("vy", []):
        out += [f"![{title}]({path})", ""]
    out += ["## Provenance", "", provenance_section(result), ""]
    vehicles = estimator_vehicle_table(result)
    if vehicles:
        out += ["### The model-based estimators' vehicle parameters", "",
                "Each single-track set given to an estimator (`vehicle`), with its source: "
                "identified from data, or the oracle derived from the truth plant.", "",
                vehicles, ""]
    out += ["## More", "",
            f"- [`{APPENDIX}`]({APPENDIX}): every metric per cell (the tables of "
            "`metrics.csv`), consistency (NEES, NIS), each estimator in detail, RMSE and MAE "
            "figures, the estimators' parameters.",
            f"- `{TIMINGS_MD}`, `{TIMINGS_CSV}`: compute cost per step, wall time, machine and "
            "commit of the run that wrote this folder; not committed (they differ from run to "
            "run).",
            "- `metrics.csv`, `metrics.parquet`: the tidy table (estimator, cell, speed_kmh, "
            "mu, metric, unit, value, error); `estimates.parquet`: every estimate (estimator, "
            "cell, t and the outputs; not committed).", ""]
    return "\n".join(out)


def render_appendix(result: StudyResult, figure_files: dict[str, Any]) -> str:
    """The markdown text of ``appendix.md``."""
    names = [e.name for e in result.estimators]
    out = [f"# Appendix: {result.name}", "", "Back to [the report](report.md).", "",
           "## Each estimator", ""] + [f"- {d}" for d in estimator_details(result)] + [""]
    out += ["## Tables per metric", "",
            "One table per metric, as in `metrics.csv`; the best estimator of each cell (lowest "
            "value) is in bold. RMSE and MAE follow the reference's eqs. 9 and 10; the "
            "normalised RMSE divides by the RMS of the true vy; the estimated sideslip is "
            "atan2(vy, vx) with the estimator's own vx where it gives one, else the ESP's vx.",
            ""]
    for metric in TABLE_METRICS:
        info = METRIC_INFO[metric]
        out += [f"### {info.label} [{info.unit}]", "", metric_table(result, metric), ""]
    out += _oracle_notes(result)
    cons = consistency_table(result)
    if cons:
        out += ["## Consistency (estimators with a covariance)", "",
                "NEES of vy (1 degree of freedom; consistent: 1) and NIS (degrees of freedom = "
                "channels measured; consistent: their number). The bounds are the 95 % "
                "chi-square interval of the time average assuming independent samples; "
                "successive samples are correlated, so they are narrow: read them with the "
                "fraction of samples above the per-sample 95 % point (consistent: about 0.05).",
                "", cons, ""]
    if any(n in LOVO_ESTIMATORS for n in names):
        lovo = lovo_table()
        if lovo:
            out += ["## Cross-vehicle evaluation of `portable` (leave one vehicle out)", "",
                    lovo, ""]
    out += ["## Figures", "", "One panel per cell, one bar per estimator (its colour in every "
            "figure; a variant hatched), one axis for all panels.", ""]
    out += _figure_link(figure_files, "rmse", "RMSE of vy by cell and estimator")
    out += _figure_link(figure_files, "mae", "MAE of vy by cell and estimator")
    out += limit_section(result, figure_files.get("limit", []))
    out += ["## Estimators", "",
            "Class, constructor parameters, and what the estimator reports about itself (e.g. "
            "a checkpoint hash):", "", "```json",
            json.dumps(result.provenance.get("estimators", {}), indent=2, sort_keys=True,
                       default=str), "```", ""]
    return "\n".join(out)


def timings_text(result: StudyResult, report_s: float) -> str:
    """The markdown text of ``timings.md``: what differs from run to run."""
    p, st = result.provenance, result.stats
    m = p.get("machine", {})
    cost = result.metrics[result.metrics["metric"].isin(TIMING_METRICS)]
    med = cost.groupby("estimator")["value"].median().dropna().sort_values()
    rows = [
        ("started", p.get("started")),
        ("wall time", f"{st.get('wall_s', np.nan) + report_s:.1f} s in all: simulation "
                      f"{st.get('simulate_s', 0.0):.1f} s "
                      f"({'simulated now' if st.get('simulated') else 'from cache'}), estimation "
                      f"{st.get('estimate_s', 0.0):.1f} s ({st.get('estimated', 0)} tasks run, "
                      f"{st.get('cached', 0)} from cache), report {report_s:.1f} s"),
        ("execution", p.get("execution")),
        ("machine", f"{m.get('host')}, {m.get('os')}, {m.get('cpu')}, {m.get('cpu_count')} "
                    f"CPUs, Python {m.get('python')}"),
        ("git commit", p.get("git_commit")),
    ]
    info = METRIC_INFO["us_per_step"]
    out = [f"# Timings of this run: {result.name}", "",
           "Written by every run and not committed (`reports/.gitignore`): the numbers below "
           "differ from run to run and machine to machine. The report is `report.md`.", "",
           "| item | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows] + [""]
    if len(med):
        out += ["Median compute cost per 200 Hz step: " + ", ".join(
            f"{n} {v:.1f} µs" for n, v in med.items()) + ".", ""]
    out += [f"## {info.label} [{info.unit}]", "",
            "The wall time of `run` per sample, after an untimed warm-up call, in the process "
            "that ran the estimate, with the other workers busy beside it"
            " (over the whole stream: `run` returns the NIS columns too); an estimate "
            "taken from the cache keeps the time of the run that made it. As "
            f"`{TIMINGS_CSV}`.", "", metric_table(result, "us_per_step"), ""]
    return "\n".join(out)


def write_report(result: StudyResult, out_dir: str | Path,
                 progress: ProgressHook | None = None, workers: int | None = None) -> Path:
    """Write ``report.md``, ``appendix.md``, ``timings.md`` and the figures into ``out_dir``.

    Parameters
    ----------
    result : StudyResult
        What :func:`study.runner.run_study` or :func:`study.runner.run_on_dataset` returned.
    out_dir : path
        Output folder (``report.md``, ``appendix.md``, ``timings.md``, ``figures/``).
    progress : ProgressHook, optional
        Progress reporting (stage ``report``).
    workers : int, optional
        Local processes drawing the figures (default: CPU cores; 1: in this process).

    Returns
    -------
    Path
        The report file (``report.md``).
    """
    t0 = time.perf_counter()
    progress = progress or NullProgress()
    out = Path(out_dir)
    fig_dir = out / "figures"
    plan = figures.plan(result)
    progress.start("report", len(plan) + 1)
    vy_slots = {i: k for k, i in enumerate(i for i, p in enumerate(plan) if p[0] == "vy")}
    files: dict[str, Any] = {"vy": [None] * len(vy_slots)}

    def on_done(i: int, path: Path) -> None:
        kind, _, _, title = plan[i]
        rel = Path(path).relative_to(out).as_posix()
        if kind == "vy":
            files["vy"][vy_slots[i]] = (title, rel)
        else:
            files[kind] = rel
        progress.advance("report")

    tasks = [(kind, arg, result, fig_dir / name) for kind, arg, name, _ in plan]
    execute.run_tasks(figures.draw, tasks, on_done, workers=workers)
    files["limit"] = [(f"At the limit: {cell}", Path(limit_figures.draw(
        result, cell, fig_dir / name)).relative_to(out).as_posix())
        for cell, name in limit_figures.plan(result)]
    path = write_text_atomic(render(result, files), out / "report.md")
    write_text_atomic(render_appendix(result, files), out / APPENDIX)
    write_text_atomic(timings_text(result, time.perf_counter() - t0), out / TIMINGS_MD)
    progress.advance("report")
    return path
