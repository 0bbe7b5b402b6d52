"""Run the estimators on imported logs: metrics, estimates and one report for all the logs.

The work goes to the study runner's dataset entry point (:func:`study.runner.run_on_dataset`,
:func:`study.report.write_report`) where that is installed, so logs get the same metrics and
report as a simulated study; this module adds the log part of the report (files, channels,
truth, skipped estimators, import warnings). Without the runner it falls back to a minimal
scorer of its own: RMSE and MAE of vy per estimator and cell, in ``metrics.csv`` and
``report.md``.

Every input is checked (map, vehicle, files, estimator names) before anything is written.
"""

from __future__ import annotations

import inspect
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from study.logs.channel_map import ChannelMap, load_map
from study.logs.errors import LogError, LogWarning
from study.logs.importer import LogImport, import_logs
from study.logs.select import split_runnable
from vehicle.channels import SENSOR_NAMES
from vehicle.params import load_vehicle

DEFAULT_VEHICLE = "sedan_d"
#: Where the log part goes in the runner's report (before its findings).
_ANCHOR = "## Findings"


@dataclass(frozen=True)
class LogRun:
    """What a run on logs produced.

    Attributes
    ----------
    imported : LogImport
        The dataset and its import warnings.
    estimators : tuple of str
        The estimators run.
    skipped : dict
        Estimator name -> why it was not run (the channels it lacks).
    warnings : tuple of LogWarning
        Import warnings and run notes (e.g. no vehicle given), as in the report.
    metrics : DataFrame
        ``estimator``, ``cell``, ``metric``, ``unit``, ``value`` (at least ``rmse_vy`` and
        ``mae_vy``; NaN without truth).
    report : Path
        The report file.
    runner : bool
        Whether the study runner did the work (False: the minimal fallback scorer).
    """

    imported: LogImport
    estimators: tuple[str, ...]
    skipped: dict[str, str]
    warnings: tuple[LogWarning, ...]
    metrics: pd.DataFrame
    report: Path
    runner: bool
    extra: dict[str, Any] = field(default_factory=dict)

    def table(self, metric: str = "rmse_vy") -> pd.DataFrame:
        """One metric as a table: rows estimators, columns cells."""
        m = self.metrics[self.metrics["metric"] == metric]
        return m.pivot(index="estimator", columns="cell", values="value")


def _write_text_atomic(text: str, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def log_section(run_imp: LogImport, vehicle: str, estimators: Sequence[str],
                skipped: dict[str, str], warnings: Sequence[LogWarning]) -> str:
    """The report's part about the logs: files, channels, truth, skipped, warnings."""
    ds = run_imp.dataset
    runs = ds.runs
    out = ["## Logs", ""]
    out += ["| cell | log file | segment | time [s] | mean speed [km/h] |",
            "|---|---|---|---|---:|"]
    for row in runs.itertuples():
        out.append(f"| {row.cell} | `{row.log_file}` | {row.segment or '(whole log)'} | "
                   f"{row.t_start_s:g} to {row.t_end_s:g} | {row.speed_kmh:.1f} |")
    absent = [c for c in SENSOR_NAMES if c not in run_imp.channels]
    out += ["", f"Channel map: `{ds.attrs.get('map')}`. Vehicle of the model-based estimators: "
            f"`{vehicle}`. Resampled to 200 Hz.", "",
            f"Channels the logs give: {', '.join(run_imp.channels)}. Absent: "
            f"{', '.join(absent) or 'none'}.", ""]
    if run_imp.has_truth:
        out += ["Truth: lateral velocity from the logs (`true_vy`); the errors below are "
                "against it.", ""]
    else:
        out += ["**Truth: none.** The map gives no lateral-velocity truth: the estimates are "
                "written, but there are no error metrics (every error value is n/a).", ""]
    out += [f"Estimators run: {', '.join(estimators)}."]
    if skipped:
        out += ["", "Skipped:", ""] + [f"- **{n}**: {why}" for n, why in skipped.items()]
    out += ["", "Import warnings:" if warnings else "Import warnings: none.", ""]
    out += [f"- {w}" for w in warnings]
    return "\n".join(out) + ("\n" if warnings else "")


def _resolve(names: Sequence[str], vehicle: str, classes: Mapping[str, type]
             ) -> list[tuple[str, type, dict[str, Any]]]:
    """(name, class, constructor kwargs): the log's vehicle to every estimator taking one."""
    from estimators.registry import get_class

    out = []
    for name in names:
        cls = classes[name] if name in classes else get_class(name)
        params = inspect.signature(cls.__init__).parameters
        out.append((name, cls, {"vehicle": vehicle} if "vehicle" in params else {}))
    return out


def _fallback(imp: LogImport, ests: list[tuple[str, type, dict[str, Any]]], out: Path
              ) -> tuple[pd.DataFrame, Path]:
    """Minimal scorer: RMSE and MAE of vy per estimator and cell, a plain report."""
    ds = imp.dataset
    rows, frames = [], []
    for name, cls, kwargs in ests:
        est = cls(**kwargs)
        for run_id, cell in zip(ds.runs["run_id"], ds.runs["cell"], strict=True):
            s = ds.stream(int(run_id))
            est_out = est.run(s[["t", *imp.channels]])
            err = est_out["vy"].to_numpy() - s["true_vy"].to_numpy()
            rmse = float(np.sqrt(np.mean(err**2)))
            mae = float(np.mean(np.abs(err)))
            for metric, value in (("rmse_vy", rmse), ("mae_vy", mae)):
                rows.append({"estimator": name, "cell": cell, "metric": metric, "unit": "m/s",
                             "value": value})
            frames.append(est_out.assign(estimator=name, cell=cell))
    metrics = pd.DataFrame(rows, columns=["estimator", "cell", "metric", "unit", "value"])
    out.mkdir(parents=True, exist_ok=True)
    _write_text_atomic(metrics.to_csv(index=False), out / "metrics.csv")
    estimates = pd.concat(frames, ignore_index=True)
    tmp = out / ".estimates.parquet.tmp"
    estimates.to_parquet(tmp, index=False)
    os.replace(tmp, out / "estimates.parquet")
    lines = ["# Lateral-velocity estimators on logs", "", _ANCHOR, "",
             "RMSE and MAE of vy per estimator and cell (reference eqs. 9, 10), from the "
             "minimal scorer of study.logs (the study runner is not installed). Every sample is "
             "scored.", ""]
    for metric, label in (("rmse_vy", "RMSE of vy [m/s]"), ("mae_vy", "MAE of vy [m/s]")):
        table = metrics[metrics["metric"] == metric].pivot(index="estimator", columns="cell",
                                                           values="value")
        lines += [f"### {label}", "", "| estimator | " + " | ".join(table.columns) + " |",
                  "|---|" + "---:|" * len(table.columns)]
        lines += [f"| {e} | " + " | ".join("n/a" if not np.isfinite(v) else f"{v:.4f}"
                                           for v in table.loc[e]) + " |" for e in table.index]
        lines.append("")
    report = out / "report.md"
    _write_text_atomic("\n".join(lines), report)
    return metrics, report


def _with_runner(imp: LogImport, ests: list[tuple[str, type, dict[str, Any]]],
                 skipped: dict[str, str], vehicle: str, out: Path, workers: int | None,
                 progress: Any, name: str) -> tuple[pd.DataFrame, Path]:
    from study.report import write_report
    from study.runner import run_on_dataset
    from study.tasks import EstimatorEntry

    ds = imp.dataset
    # Ready entries, not names: the selection (and its channel check) is done here already.
    entries = [EstimatorEntry(name=n, cls=c, params=kw) for n, c, kw in ests]
    result = run_on_dataset(
        ds, entries, out, workers=workers, progress=progress, study_name=name,
        study_defaults={"vehicle": vehicle},
        provenance={"logs": ds.attrs["logs"], "map": ds.attrs["map"], "vehicle": vehicle,
                    "import_warnings": ds.attrs["warnings"]})
    result.skipped.update(skipped)
    return result.metrics, write_report(result, out, progress=progress)


def _runner_available() -> bool:
    try:
        import study.report  # noqa: F401
        import study.runner  # noqa: F401
    except ImportError:
        return False
    return True


def run_logs(
    logs: Sequence[str | Path],
    channel_map: ChannelMap | str | Path,
    out_dir: str | Path,
    *,
    vehicle: str | Path | None = None,
    estimators: Sequence[str] | None = None,
    workers: int | None = None,
    progress: Any = None,
    use_runner: bool | None = None,
    name: str = "logs",
    classes: Mapping[str, type] | None = None,
) -> LogRun:
    """Import logs, run every estimator that can run on their channels, score, report.

    Parameters
    ----------
    logs : sequence of path
        Log files; all together make one report.
    channel_map : ChannelMap or path
        The channel map (TOML) for every log.
    out_dir : path
        Output folder: ``metrics.csv``, ``estimates.parquet``, ``report.md`` (and, with the
        runner, its other outputs and cache).
    vehicle : str or Path, optional
        The logged vehicle (preset name or TOML) for the model-based estimators and the
        road-wheel / wheel-speed conversions; default sedan_d, with a warning in the report.
    estimators : sequence of str, optional
        Names to run (default: every registered one); those whose channels the logs lack
        are skipped and listed with the missing channels.
    workers, progress
        Passed to the runner (see :func:`study.runner.run_on_dataset`).
    use_runner : bool, optional
        Force (True) or avoid (False) the study runner; default: use it if installed.
    name : str
        Title of the report.
    classes : mapping, optional
        Name -> estimator class, looked up before the registry (estimators without an entry
        point); with ``estimators`` None they are run too.

    Raises
    ------
    LogError
        A bad log, or no estimator can run on the logs' channels.
    vehicle.config.ConfigError
        A bad map or vehicle file.
    estimators.registry.UnknownEstimatorError
        An unknown estimator name.
    """
    from estimators.registry import available

    cmap = channel_map if isinstance(channel_map, ChannelMap) else load_map(channel_map)
    notes = []
    if vehicle is None:
        vehicle = DEFAULT_VEHICLE
        notes.append(LogWarning(cmap.source, "", "",
                                f"no vehicle given: the model-based estimators use the "
                                f"{DEFAULT_VEHICLE} preset, not the logged car (give --vehicle)"))
    vehicle = str(vehicle)
    vp = load_vehicle(vehicle)
    imp = import_logs(logs, cmap, vp)
    explicit = estimators is not None
    classes = dict(classes or {})
    names = list(estimators) if explicit else sorted(set(available()) | set(classes))
    runnable, skipped = split_runnable(names, imp.channels, explicit=explicit, classes=classes)
    if not runnable:
        raise LogError("no estimator can run on the logs' channels "
                       f"({', '.join(imp.channels)}): "
                       + "; ".join(f"{n} {why}" for n, why in skipped.items()))
    warnings = (*imp.warnings, *notes)
    out = Path(out_dir)
    runner = _runner_available() if use_runner is None else use_runner
    ests = _resolve(runnable, vehicle, classes)
    if runner:
        metrics, report = _with_runner(imp, ests, skipped, vehicle, out, workers, progress, name)
    else:
        metrics, report = _fallback(imp, ests, out)
    text = report.read_text(encoding="utf-8")
    section = log_section(imp, vehicle, runnable, skipped, warnings)
    head, sep, tail = text.partition(_ANCHOR)
    text = head + section + "\n" + sep + tail if sep else text + "\n" + section
    _write_text_atomic(text, report)
    return LogRun(imported=imp, estimators=tuple(runnable), skipped=skipped, warnings=warnings,
                  metrics=metrics, report=report, runner=runner)
