"""The README's numbers against the committed artefacts they come from (issue 23).

Each ``check_*`` function reads one group of figures out of the README text with a regex
anchored on the words around it and returns the mismatches against the artefact
(``reports/reference/metrics.csv``, ``estimators/data/vehicles/*.toml``,
``estimators/learned/data/lovo.csv`` / ``lovo.json``, ``benchmarks/results/*.json``,
``pyproject.toml``'s entry points) or the tests' own tolerance constants (read with
:mod:`ast`, without importing the test modules). A number is "right" when the artefact's
value rounds to it at the digits the README gives. ``test_an_edited_number_fails`` edits one
number of each group (e.g. ``hybrid_ekf 0.0026`` -> ``0.0027``, ``allows 15 %`` -> ``allows
3.5 %``, ``0.59-1.26x`` -> ``0.59-1.30x``, leaving ``tcn`` out of the reference list) and
requires its check to report it; a README rewording that drops an anchor fails with "not
found", never passes silently.
"""

from __future__ import annotations

import ast
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
METRICS = ROOT / "reports" / "reference" / "metrics.csv"
VEHICLES = ROOT / "estimators" / "data" / "vehicles"
LOVO_CSV = ROOT / "estimators" / "learned" / "data" / "lovo.csv"
LOVO_JSON = ROOT / "estimators" / "learned" / "data" / "lovo.json"
NUM = r"(-?\d+(?:\.\d+)?)"


def _close(stated: str, actual: float) -> bool:
    """``actual`` rounds to ``stated`` at its digits (half a unit of the last digit)."""
    decimals = len(stated.split(".")[1]) if "." in stated else 0
    return abs(float(stated) - actual) <= 0.5 * 10.0 ** -decimals + 1e-12


def _find(pattern: str, text: str, what: str) -> re.Match:
    m = re.search(pattern, text, flags=re.S)
    if m is None:
        raise AssertionError(f"README: {what} not found (pattern {pattern!r})")
    return m


def _constant(path: Path, name: str) -> float:
    """A module-level constant of a test file, read without importing it."""
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == name for t in node.targets):
            return float(ast.literal_eval(node.value))
    raise AssertionError(f"{path.name}: no constant {name}")


def _metrics() -> pd.DataFrame:
    return pd.read_csv(METRICS)


def _registered() -> set[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return set(project["entry-points"]["lateral_velocity.estimators"])


def _mean_rmse(metrics: pd.DataFrame) -> pd.DataFrame:
    """Mean RMSE of vy over the four friction values, estimator x speed [m/s]."""
    r = metrics[metrics.metric == "rmse_vy"]
    return r.groupby(["estimator", "speed_kmh"]).value.mean().unstack()


def _paragraph(text: str) -> str:
    return _find(r"Reference results \(.*?\n## ", text, "the reference-results paragraph").group(0)


def check_reference_list(text: str) -> list[str]:
    """Every registered estimator's 30 / 50 / 70 km/h mean RMSE, best at 70 km/h first."""
    para = _paragraph(text)
    rows = re.findall(rf"\b([a-z][a-z0-9_]*) {NUM} / {NUM} / {NUM}", para)
    table = _mean_rmse(_metrics())
    bad = []
    names = [r[0] for r in rows]
    if set(names) != _registered() or len(names) != len(set(names)):
        bad.append(f"estimators listed {sorted(names)} != registered {sorted(_registered())}")
    for name, *vals in rows:
        if name not in table.index:
            bad.append(f"{name}: not in metrics.csv")
            continue
        for speed, v in zip((30.0, 50.0, 70.0), vals, strict=True):
            if not _close(v, table.loc[name, speed]):
                bad.append(f"{name} {speed:.0f} km/h: README {v}, metrics.csv "
                           f"{table.loc[name, speed]:.5f}")
    seventy = [table.loc[n, 70.0] for n in names if n in table.index]
    if seventy != sorted(seventy):
        bad.append("not ordered by the 70 km/h mean RMSE")
    return bad


def check_oracle_gap(text: str) -> list[str]:
    """'the same accuracy to within X m/s ... largest NAME at 70 km/h, Y'."""
    para = _paragraph(text)
    m = _find(rf"to within {NUM} m/s \(these means.*?largest ([a-z_]+) at 70 km/h, {NUM}\)",
              para, "the oracle gap")
    table = _mean_rmse(_metrics())
    gaps = {(o[: -len("_oracle")], s): abs(table.loc[o, s] - table.loc[o[: -len("_oracle")], s])
            for o in table.index if o.endswith("_oracle") for s in table.columns}
    (worst, speed), gap = max(gaps.items(), key=lambda kv: kv[1])
    bad = []
    if gap > float(m.group(1)):
        bad.append(f"largest oracle gap {gap:.4f} > README's {m.group(1)}")
    if (m.group(2), speed) != (worst, 70.0) or not _close(m.group(3), gap):
        bad.append(f"largest gap is {worst} at {speed:.0f} km/h, {gap:.4f}; README "
                   f"{m.group(2)}, {m.group(3)}")
    return bad


def check_50kmh_dry(text: str) -> list[str]:
    """The 50 km/h dry cells: the hybrids' nRMSE, everyone else above 1, the truth's RMS."""
    para = _paragraph(text)
    m = _find(rf"At 50 km/h.*?hybrid {NUM} / {NUM}, hybrid_ekf {NUM} / {NUM}; the others from "
              rf"{NUM}, ([a-z_]+), up\)", para, "the 50 km/h dry-cell sentence")
    rms = _find(rf"RMS {NUM} m/s in\s+those two cells; {NUM} on μ 0.5, {NUM} on μ 0.3, {NUM} "
                r"over all four", para, "the 50 km/h truth RMS")
    met = _metrics()
    c50 = met[met.speed_kmh == 50.0]
    nr = c50[c50.metric == "nrmse_vy"].pivot_table(index="estimator", columns="mu",
                                                    values="value")
    bad = []
    for (name, mu), v in zip([("hybrid", 0.85), ("hybrid", 1.0), ("hybrid_ekf", 0.85),
                              ("hybrid_ekf", 1.0)], m.groups()[:4], strict=True):
        if not _close(v, nr.loc[name, mu]):
            bad.append(f"{name} 50 km/h μ {mu}: README {v}, metrics.csv {nr.loc[name, mu]:.4f}")
    others = nr.drop(index=["hybrid", "hybrid_ekf"])[[0.85, 1.0]]
    low = others.min(axis=1)
    if not (low > 1.0).all():
        bad.append(f"not every other estimator above 1: {low[low <= 1.0].to_dict()}")
    if not _close(m.group(5), low.min()) or m.group(6) != low.idxmin():
        bad.append(f"lowest other: {low.idxmin()} {low.min():.4f}; README {m.group(6)} "
                   f"{m.group(5)}")
    ekf = c50[c50.estimator == "ekf"].pivot_table(index="mu", columns="metric", values="value")
    true_rms = ekf.rmse_vy / ekf.nrmse_vy
    pooled = math.sqrt(float((ekf.n_samples * true_rms**2).sum() / ekf.n_samples.sum()))
    want = [true_rms[0.85], true_rms[1.0], true_rms[0.5], true_rms[0.3], pooled]
    for v, actual in zip((rms.group(1), *rms.groups()), want, strict=True):
        if not _close(v, actual):
            bad.append(f"true vy RMS: README {v}, metrics.csv {actual:.4f}")
    return bad


def check_ekf_mu_table(text: str) -> list[str]:
    """The reference-study rows of the friction-adaptive EKF's table (nRMSE and NEES)."""
    rows = re.findall(rf"^\| (\d+) km/h, μ {NUM} \| {NUM} \| {NUM} \| [^|]*\| {NUM} \| {NUM} \|$",
                      text, flags=re.M)
    if len(rows) < 5:
        return [f"ekf_mu table: {len(rows)} rows found, 5 expected"]
    met = _metrics()
    bad = []
    for speed, mu, *vals in rows:
        cell = met[(met.speed_kmh == float(speed)) & (met.mu == float(mu))]
        for (est, metric), v in zip([("ekf", "nrmse_vy"), ("ekf_mu", "nrmse_vy"),
                                     ("ekf", "nees_mean"), ("ekf_mu", "nees_mean")], vals,
                                    strict=True):
            actual = cell[(cell.estimator == est) & (cell.metric == metric)].value.item()
            if not _close(v, actual):
                bad.append(f"{speed} km/h μ {mu} {est} {metric}: README {v}, {actual:.4f}")
    return bad


def check_identified_stiffness(text: str) -> list[str]:
    """Identified and oracle axle stiffnesses (kN/rad), the largest deviation, the test's 15 %."""
    para = _find(r"Identified against oracle axle stiffnesses.*?allows (\d+(?:\.\d+)?) %\)",
                 text, "the identified-stiffness paragraph")
    rows = re.findall(rf"\b([a-z][a-z0-9_]*) {NUM} /\s+{NUM} vs {NUM} /\s+{NUM}", para.group(0))
    bad = []
    names = {p.stem for p in VEHICLES.glob("*.toml") if not p.stem.endswith("_oracle")}
    if {r[0] for r in rows} != names:
        bad.append(f"cars listed {sorted(r[0] for r in rows)} != shipped {sorted(names)}")
    devs = {}
    for name, *vals in rows:
        files = [tomllib.loads((VEHICLES / f"{n}.toml").read_text())
                 for n in (name, f"{name}_oracle")]
        actual = [f[f"cornering_stiffness_{axle}_n_rad"] / 1e3 for f in files
                  for axle in ("front", "rear")]
        for v, a in zip(vals, actual, strict=True):
            if not _close(v, a):
                bad.append(f"{name}: README {v}, TOML {a:.2f} kN/rad")
        for axle, ident, oracle in (("front", actual[0], actual[2]),
                                    ("rear", actual[1], actual[3])):
            devs[(name, axle)] = 100.0 * (ident / oracle - 1.0)
    m = _find(rf"all within {NUM} %, the largest ([a-z0-9_]+) (front|rear), {NUM} %",
              para.group(0), "the stiffness deviation")
    (car, axle), worst = max(devs.items(), key=lambda kv: abs(kv[1]))
    if abs(worst) > float(m.group(1)) or (m.group(2), m.group(3)) != (car, axle) \
            or not _close(m.group(4), worst):
        bad.append(f"largest deviation {car} {axle} {worst:+.2f} %; README {m.group(0)!r}")
    rel = _constant(ROOT / "tests" / "estimators" / "test_est_identify.py",
                    "SHIPPED_STIFFNESS_REL")
    if not math.isclose(float(para.group(1)), 100.0 * rel):
        bad.append(f"README: the test allows {para.group(1)} %; test_est_identify.py "
                   f"SHIPPED_STIFFNESS_REL = {rel}")
    return bad


def check_commonroad_tolerance(text: str) -> list[str]:
    """The CommonRoad cross-check's tolerances as the test states them."""
    m = _find(rf"CommonRoad's\s+multi-body model.*?`tests/vehicle/test_commonroad.py`, allows "
              rf"{NUM} % and {NUM} m/s\)", text, "the CommonRoad tolerances")
    path = ROOT / "tests" / "vehicle" / "test_commonroad.py"
    rel, vy = _constant(path, "STEADY_YAW_RATE_REL"), _constant(path, "STEADY_VY_M_S")
    if not (math.isclose(float(m.group(1)), 100.0 * rel) and math.isclose(float(m.group(2)), vy)):
        return [f"README allows {m.group(1)} % / {m.group(2)} m/s; test_commonroad.py "
                f"{100 * rel} % / {vy} m/s"]
    return []


def check_lovo(text: str) -> list[str]:
    """The leave-one-vehicle-out figures against lovo.csv and lovo.json."""
    import json

    para = _find(r"Leave-one-vehicle-out on the six-car fleet.*?not the shipped model\.", text,
                 "the LOVO paragraph").group(0)
    lovo = pd.read_csv(LOVO_CSV)
    meta = json.loads(LOVO_JSON.read_text())
    bad = []
    cfg = _find(r"its configuration, `([a-z_]+)`,\s+retrained per split with a (\d+) s budget",
                para, "the LOVO configuration")
    if f"--config {cfg.group(1)} " not in meta["command"] \
            or float(cfg.group(2)) != meta["config"]["budget_s"]:
        bad.append(f"LOVO config/budget {cfg.groups()} vs lovo.json {meta['command']!r}")
    ratio = _find(rf"is {NUM}-{NUM}x that of a\s+model trained on that car alone \(below 1 on "
                  r"(\d) of the (\d) cars\)", para, "the LOVO ratios")
    if not (_close(ratio.group(1), lovo.ratio.min()) and _close(ratio.group(2), lovo.ratio.max())):
        bad.append(f"ratio range {lovo.ratio.min():.3f}-{lovo.ratio.max():.3f}; README "
                   f"{ratio.group(1)}-{ratio.group(2)}")
    if (int(ratio.group(3)), int(ratio.group(4))) != (int((lovo.ratio < 1).sum()), len(lovo)):
        bad.append(f"below 1 on {(lovo.ratio < 1).sum()} of {len(lovo)}")
    models = meta["models"]
    budget = _find(r"(\d) of the (\d) other-cars models\s+were stopped by the budget", para,
                   "the LOVO budget stops")
    n_budget = sum(m["cross"]["epochs"]["stopped_by"] == "budget" for m in models.values())
    if (int(budget.group(1)), int(budget.group(2))) != (n_budget, len(models)):
        bad.append(f"{n_budget} of {len(models)} cross models stopped by the budget")
    same = _find(rf"same-car models stopped early after {NUM}-{NUM} s of training,\s+with RMSE "
                 rf"up to {NUM} m/s", para, "the LOVO same-car models")
    secs = [m["same"]["training_seconds"] for m in models.values()]
    if not all(m["same"]["epochs"]["stopped_by"] == "patience" for m in models.values()):
        bad.append("not every same-car model stopped early (patience)")
    if not (_close(same.group(1), min(secs)) and _close(same.group(2), max(secs))
            and _close(same.group(3), lovo.rmse_same_m_s.max())):
        bad.append(f"same-car {min(secs):.1f}-{max(secs):.1f} s, RMSE up to "
                   f"{lovo.rmse_same_m_s.max():.3f}; README {same.groups()}")
    return bad


def _results(name: str) -> dict:
    import json

    return json.loads((ROOT / "benchmarks" / "results" / name).read_text())


def check_bench_estimators(text: str) -> list[str]:
    """The ``run``/per-step table against ``benchmarks/results/bench_estimators.json``: the
    file's times as the README quotes them, its load, the range of file / table ratios and
    ekf_mu / ekf in both."""
    rows = dict((r[0], (float(r[1]), float(r[2]))) for r in re.findall(
        rf"^\| ([a-z_]+) \| {NUM} \| {NUM} \| [^|]*\| [^|]*\|$", text, flags=re.M))
    res = _results("bench_estimators.json")
    filed = {r["estimator"]: (r["run_us_per_sample"], r["per_step_us_per_sample"])
             for r in res["rows"]}
    bad = []
    if set(rows) != set(filed):
        return [f"table rows {sorted(rows)} != bench_estimators.json {sorted(filed)}"]
    m = _find(rf"a run at (\d\d:\d\d) UTC the same day, load {NUM}: every time there is "
              rf"{NUM}-{NUM}x the\s+table's \(ekf {NUM}, ekf_mu {NUM} µs\).*?ekf_mu / ekf "
              rf"{NUM} in\s+the table, {NUM} in the file", text, "the bench_estimators.json note")
    ratios = [f / t for e in rows for f, t in zip(filed[e], rows[e], strict=True)]
    want = [res["load_average_before"], min(ratios), max(ratios), filed["ekf"][0],
            filed["ekf_mu"][0], rows["ekf_mu"][0] / rows["ekf"][0],
            filed["ekf_mu"][0] / filed["ekf"][0]]
    for v, actual in zip(m.groups()[1:], want, strict=True):
        if not _close(v, actual):
            bad.append(f"bench_estimators: README {v}, computed {actual:.3f}")
    if m.group(1) != res["utc"][11:16]:
        bad.append(f"bench_estimators.json is of {res['utc']}, README {m.group(1)}")
    return bad


def check_export_c(text: str) -> list[str]:
    """The C step's times and load against ``benchmarks/results/export_c.json``."""
    m = _find(r"times each\s+step on the 70 km/h, μ 1 record at load ([\d.]+): (.*?) µs per "
              r"sample;\s+`benchmarks/results/export_c.json`", text, "the export_c timings")
    res = _results("export_c.json")
    quoted = dict((n, v) for n, v in re.findall(rf"([a-z_]+)\s+{NUM}", m.group(2)))
    filed = {n: e["us_per_step"] for n, e in res["estimators"].items()}
    bad = [] if _close(m.group(1), res["load_before"]) else [f"load {res['load_before']}"]
    if set(quoted) != set(filed):
        bad.append(f"estimators {sorted(quoted)} != export_c.json {sorted(filed)}")
    bad += [f"{n}: README {v}, export_c.json {filed[n]}" for n, v in quoted.items()
            if n in filed and not _close(v, filed[n])]
    if any(e["max_abs_dvy_m_s"] != 0.0 for e in res["estimators"].values()):
        bad.append("export_c.json: not bit for bit")
    return bad


def check_bench_memory(text: str) -> list[str]:
    """``simulate``'s memory fit against ``benchmarks/results/bench_memory.json`` (the
    "imports" are the fit's base, as ``bench_memory.py`` prints it)."""
    m = _find(rf"`benchmarks/results/bench_memory.json`\): {NUM} MiB of imports \(the fit's "
              rf"base\), {NUM} MB per\s+run-second of the largest batch at once and {NUM} MB per"
              rf"\s+run-second of the dataset \(128 runs\s+in one batch: {NUM} MiB\)", text,
              "the memory fit")
    res = _results("bench_memory.json")
    fit = res["fit"]
    one_batch = [r for r in res["runs"] if r["n"] == r["max_batch"] == 128]
    want = [fit["base_bytes"] / 2**20,
            fit["batch_bytes_per_run_s"] / 1e6, fit["dataset_bytes_per_run_s"] / 1e6,
            one_batch[0]["peak_bytes"] / 2**20]
    return [f"bench_memory: README {v}, bench_memory.json {a:.4f}"
            for v, a in zip(m.groups(), want, strict=True) if not _close(v, a)]


CHECKS = [check_reference_list, check_oracle_gap, check_50kmh_dry, check_ekf_mu_table,
          check_identified_stiffness, check_commonroad_tolerance, check_lovo,
          check_bench_estimators, check_export_c, check_bench_memory]


@pytest.fixture(scope="module")
def readme() -> str:
    return README.read_text()


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__)
def test_readme_matches_the_artefacts(readme, check):
    assert check(readme) == []


#: One edit per check, each of a single number (or name) the check must catch.
EDITS = [
    (check_reference_list, "hybrid_ekf 0.0026 / 0.0171", "hybrid_ekf 0.0027 / 0.0171"),
    (check_reference_list, "\ntcn 0.039 / 0.090 / 0.707, ", "\n"),  # an estimator left out
    (check_oracle_gap, "largest ukf at 70 km/h, 0.0107", "largest ukf at 70 km/h, 0.0117"),
    (check_50kmh_dry, "hybrid 0.37 / 0.39", "hybrid 0.37 / 0.93"),
    (check_50kmh_dry, "(RMS 0.015 m/s in", "(RMS 0.06 m/s in"),
    (check_ekf_mu_table, "| 70 km/h, μ 0.3 | 0.829 | 0.192 |",
     "| 70 km/h, μ 0.3 | 0.829 | 0.129 |"),
    (check_identified_stiffness, "sedan_d 98.9 / 76.2", "sedan_d 98.9 / 76.5"),
    (check_identified_stiffness, "`test_shipped_fleet_files_are_identified_and_close_to_the_"
     "oracle`, allows 15 %", "`test_shipped_fleet_files_are_identified_and_close_to_the_oracle`"
     ", allows 3.5 %"),
    (check_commonroad_tolerance, "allows 1 % and 0.003 m/s", "allows 0.4 % and 0.0011 m/s"),
    (check_lovo, "is 0.59-1.26x that", "is 0.59-1.30x that"),
    (check_lovo, "with a 60 s budget", "with a 900 s budget"),
    (check_lovo, "up to 2.25 m/s", "up to 1.25 m/s"),
    (check_bench_estimators, "| ekf | 2.26 |", "| ekf | 2.62 |"),
    (check_bench_estimators, "(ekf 4.90, ekf_mu 7.02 µs)", "(ekf 4.90, ekf_mu 7.20 µs)"),
    (check_export_c, "ukf 8.84, linear_kf 1.83", "ukf 8.48, linear_kf 1.83"),
    (check_bench_memory, "144 MiB of imports", "145 MiB of imports"),
    (check_bench_memory, "base), 0.061 MB per", "base), 0.16 MB per"),
]


@pytest.mark.parametrize("check, old, new", EDITS, ids=[f"{c.__name__}-{i}"
                                                       for i, (c, _, _) in enumerate(EDITS)])
def test_an_edited_number_fails(readme, check, old, new):
    assert readme.count(old) == 1, f"edit anchor {old!r} not found once in the README"
    edited = readme.replace(old, new)
    try:
        problems = check(edited)
    except AssertionError as e:  # an anchor the edit broke: also a failure of the check
        problems = [str(e)]
    assert problems, f"{check.__name__} did not notice {old!r} -> {new!r}"


def test_the_number_check_reads_every_value():
    """The rounding rule: 0.0026 holds 0.00258, not 0.00266; integers hold half a unit."""
    assert _close("0.0026", 0.002577) and not _close("0.0026", 0.00266)
    assert _close("15", 15.4) and not _close("15", 15.6)
    assert np.isfinite(_mean_rmse(_metrics()).to_numpy()).all()
