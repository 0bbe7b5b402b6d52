"""Run the estimators on imported logs: metrics, estimates and one report for all the logs.

The work goes to the study runner's dataset entry point (:func:`study.runner.run_on_dataset`,
:func:`study.report.write_report`), so logs get the same selection, metrics and report as a
simulated study; this module adds the log part of the report (files, channels, truth, skipped
estimators, import warnings).

Every input is checked (map, vehicle, files, estimator names, output folder) before anything
is written.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from estimators.params import load_single_track
from study.atomic import write_text_atomic
from study.config import ScoringPolicy
from study.logs.channel_map import ChannelMap, load_map
from study.logs.errors import LogError, LogWarning
from study.logs.importer import LogImport, import_logs
from study.oracle import oracle_single_track
from study.outdir import check_out_dir
from study.report import write_report
from study.runner import run_on_dataset
from study.tasks import EstimatorEntry, check_workers, select_estimators
from vehicle.channels import SENSOR_NAMES
from vehicle.config import ConfigError, from_mapping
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
    """

    imported: LogImport
    estimators: tuple[str, ...]
    skipped: dict[str, str]
    warnings: tuple[LogWarning, ...]
    metrics: pd.DataFrame
    report: Path
    extra: dict[str, Any] = field(default_factory=dict)

    def table(self, metric: str = "rmse_vy") -> pd.DataFrame:
        """One metric as a table: one row per log or segment (in log order), estimators as
        columns (in run order)."""
        m = self.metrics[self.metrics["metric"] == metric]
        t = m.pivot(index="cell", columns="estimator", values="value")
        cells = [c for c in self.imported.dataset.runs["cell"] if c in t.index]
        return t.reindex(index=cells, columns=[e for e in self.estimators if e in t.columns]
                         ).astype(float)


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


def _estimators_vehicle(vehicle: str, estimator_vehicle: str | Path | None, vp: Any
                        ) -> tuple[Any, str, str]:
    """What the model-based estimators get as ``vehicle``, its label, and a note (or "").

    The estimators read a single-track file (:mod:`estimators.params`), not the plant file
    the import uses. Given one (``estimator_vehicle``), it is checked here, before any work;
    without one, ``vehicle`` is used if it is a single-track name or file, else a single-track
    set is derived from the plant file (:func:`study.oracle.oracle_single_track`: its tyre law
    at the static axle loads), and the report says so.
    """
    if estimator_vehicle is not None:
        load_single_track(estimator_vehicle)  # a bad file is refused here, before any work
        return str(estimator_vehicle), str(estimator_vehicle), ""
    try:
        load_single_track(vehicle)
        return vehicle, vehicle, ""
    except ConfigError:
        params = oracle_single_track(vp)
        label = f"single-track parameters derived from {vehicle}"
        return params, label, (f"the model-based estimators use {label} (its tyre law at the "
                               "static axle loads); give --estimator-vehicle with the car's "
                               "own single-track file")


def run_logs(
    logs: Sequence[str | Path],
    channel_map: ChannelMap | str | Path,
    out_dir: str | Path,
    *,
    vehicle: str | Path | None = None,
    estimator_vehicle: str | Path | None = None,
    estimators: Sequence[str | EstimatorEntry] | None = None,
    workers: int | None = None,
    progress: Any = None,
    name: str = "logs",
    min_speed_kmh: float | None = None,
) -> LogRun:
    """Import logs, run every estimator that can run on their channels, score, report.

    Parameters
    ----------
    logs : sequence of path
        Log files; all together make one report.
    channel_map : ChannelMap or path
        The channel map (TOML) for every log.
    out_dir : path
        Output folder (new, empty or written by a run before): ``metrics.csv``,
        ``metrics.parquet``, ``estimates.parquet``, ``report.md``, ``figures/``, the cache.
    vehicle : str or Path, optional
        The logged vehicle (preset name or TOML) for the import's conversions and checks and,
        unless ``estimator_vehicle`` is given, for the model-based estimators; default
        sedan_d, with a warning in the report.
    estimator_vehicle : str or Path, optional
        The single-track vehicle file (:mod:`estimators.params`) the model-based estimators
        get; default: ``vehicle`` if it is one, else derived from the plant file (noted in
        the report).
    estimators : sequence of str or EstimatorEntry, optional
        Names (or ready entries) to run; default: every registered one that can run on the
        logs' channels (the others are listed with the channels they lack).
    workers, progress
        Passed to the runner and the figure pool (see :func:`study.runner.run_on_dataset`).
    name : str
        Title of the report.
    min_speed_kmh : float, optional
        Speed gate of the metrics [km/h] (default: :class:`study.config.ScoringPolicy`'s).

    Raises
    ------
    LogError
        A bad log, or no estimator can run on the logs' channels.
    vehicle.config.ConfigError
        A bad map, vehicle file, estimator selection or output folder.
    """
    check_workers(workers)
    out = check_out_dir(out_dir, "logs")
    scoring = ScoringPolicy()
    if min_speed_kmh is not None:
        try:
            scoring = from_mapping(ScoringPolicy, {"min_speed_kmh": float(min_speed_kmh)})
        except ConfigError as exc:  # named as the option the user gave
            raise ConfigError(f"--min-speed-kmh: {str(exc).split(': ', 1)[-1]}") from None
    cmap = channel_map if isinstance(channel_map, ChannelMap) else load_map(channel_map)
    notes = []
    if vehicle is None:
        vehicle = DEFAULT_VEHICLE
        notes.append(LogWarning(cmap.source, "", "",
                                f"no vehicle given: the model-based estimators use the "
                                f"{DEFAULT_VEHICLE} preset, not the logged car (give --vehicle)"))
    vehicle = str(vehicle)
    vp = load_vehicle(vehicle)
    est_vehicle, est_label, note = _estimators_vehicle(vehicle, estimator_vehicle, vp)
    if note:
        notes.append(LogWarning(cmap.source, "", "", note))
    imp = import_logs(logs, cmap, vp)
    defaults = {"vehicle": est_vehicle}
    entries, skipped = select_estimators(None if estimators is None else list(estimators),
                                         channels=imp.channels, study_defaults=defaults)
    if not entries:
        raise LogError("no estimator can run on the logs' channels "
                       f"({', '.join(imp.channels)}): "
                       + "; ".join(f"{n} {why}" for n, why in skipped.items()))
    warnings = (*imp.warnings, *notes)
    ds = imp.dataset
    result = run_on_dataset(
        ds, entries, out, workers=workers, progress=progress, study_name=name,
        scoring=scoring,
        study_defaults=defaults, output_kind="logs",
        provenance={"logs": ds.attrs["logs"], "map": ds.attrs["map"], "vehicle": vehicle,
                    "estimator_vehicle": est_label,
                    "import_warnings": ds.attrs["warnings"]})
    result.skipped.update(skipped)
    report = write_report(result, out, progress=progress, workers=workers)
    runnable = [e.name for e in entries]
    text = report.read_text(encoding="utf-8")
    section = log_section(imp, est_label, runnable, skipped, warnings)
    head, sep, tail = text.partition(_ANCHOR)
    text = head + section + "\n" + sep + tail if sep else text + "\n" + section
    write_text_atomic(text, report)
    return LogRun(imported=imp, estimators=tuple(runnable), skipped=skipped, warnings=warnings,
                  metrics=result.metrics, report=report)
