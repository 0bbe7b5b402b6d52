"""From log files and a channel map to a :class:`vehicle.simulate.Dataset` (the data contract).

One run (cell) per log, or per segment where the map defines segments; the runs of several
logs form one dataset with consecutive ``run_id`` and a ``cell`` column (``<log>`` or
``<log>/<segment>``). Sensor channels the logs lack are *absent columns*, not NaN columns: an
estimator's required channels are then visibly missing (``Estimator.run`` and the study runner
skip it by name) instead of silently unmeasured. Truth columns are always there, NaN where the
logs lack them, because the truth is only ever scored: a NaN truth scores as "n/a". Such a
dataset is written with :func:`vehicle.dataset.save_dataset` like any other, but
:func:`vehicle.dataset.load_dataset` (which wants every sensor column) does not read it back.

Everything happens in memory: a bad file raises before anything is written anywhere.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from study.logs.channel_map import ROAD_WHEEL_ANGLE, ChannelMap, ColumnSpec, load_map
from study.logs.checks import (
    check_finite,
    check_speed_jumps,
    check_time,
    check_yaw_rate,
)
from study.logs.errors import LogError, LogWarning
from study.logs.policy import (
    Finding,
    range_findings,
    rate_findings,
    time_unit_findings,
    unit_findings,
)
from study.logs.readers import RawLog, read_log
from study.logs.resample import (
    HELD_CHANNELS,
    RATE_HZ,
    anti_alias,
    monotonic_order,
    resample,
    uniform_grid,
)
from study.logs.units import unit
from vehicle.channels import SENSOR_NAMES, TRUTH_NAMES, WHEEL_SPEED_NAMES
from vehicle.params import VehicleParams, load_vehicle
from vehicle.simulate import Dataset


@dataclass(frozen=True)
class LogImport:
    """Imported logs.

    Attributes
    ----------
    dataset : Dataset
        Runs (one per log or segment) and 200 Hz samples in the data-contract layout.
    warnings : tuple of LogWarning
        Plausibility findings, for the report.
    channels : tuple of str
        Sensor channels the logs give (the others are absent from the samples).
    has_truth : bool
        Whether the logs give lateral-velocity truth (error metrics possible).
    """

    dataset: Dataset
    warnings: tuple[LogWarning, ...]
    channels: tuple[str, ...]
    has_truth: bool


@dataclass(frozen=True)
class _Series:
    """One source column in SI units on its own, cleaned, time base."""

    t: np.ndarray
    values: np.ndarray


def _missing_column_error(raw: RawLog, missing: list[tuple[str, str]]) -> LogError:
    names = list(raw.signals)
    lines = []
    for col, key in missing:
        close = difflib.get_close_matches(col, names, n=3)
        hint = f" (close: {', '.join(close)})" if close else ""
        lines.append(f"column {col!r} for {key} not in the file{hint}")
    shown = ", ".join(names[:40]) + (" ..." if len(names) > 40 else "")
    return LogError(f"{raw.path}: " + "; ".join(lines) + f". The file has {len(names)} "
                    f"columns: {shown}")


def _numeric_values(raw: RawLog, column: str, key: str) -> np.ndarray:
    values = raw.signals[column].values
    if values.dtype != object:
        return values
    coerced = pd.to_numeric(pd.Series(values), errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(np.isnan(coerced) & pd.notna(pd.Series(values)).to_numpy())
    if len(bad):
        i = int(bad[0])
        raise LogError(f"{raw.path}: column {column!r} for {key} is not numeric ({values[i]!r} "
                       f"in data row {i + 1}); unit rows under the header? set "
                       "[reader].skip_rows in the map")
    return coerced


class _LogReader:
    """Turns one raw log into SI series per mapped key, collecting warnings."""

    def __init__(self, raw: RawLog, cmap: ChannelMap) -> None:
        self.raw = raw
        self.cmap = cmap
        self.file = str(raw.path)
        self.warnings = [LogWarning(self.file, "t", "", note) for note in raw.notes]
        self._checked_bases: set[tuple[int, float, float]] = set()
        self.t_common = self._time_column()

    def _time_column(self) -> np.ndarray | None:
        spec = self.cmap.time
        if spec.column is None:
            return None
        if spec.column not in self.raw.signals:
            raise _missing_column_error(self.raw, [(spec.column, "time.column")])
        return _numeric_values(self.raw, spec.column, "time.column") * unit(spec.unit).scale

    def _time_of(self, column: str, key: str, n: int) -> tuple[np.ndarray, str]:
        sig = self.raw.signals[column]
        if self.t_common is not None:
            if len(self.t_common) != n:
                raise LogError(f"{self.file}: column {column!r} for {key} has {n} samples, "
                               f"the time column {self.cmap.time.column!r} "
                               f"{len(self.t_common)}")
            return self.t_common, str(self.cmap.time.column)
        if sig.t is None:
            raise LogError(f"{self.file}: no time stamps for column {column!r}: name the time "
                           f"column as [time].column in the map ({self.cmap.source})")
        return sig.t, f"time stamps of {column}"

    def series(self, key: str, spec: ColumnSpec) -> _Series:
        """The mapped value in SI units (several columns averaged) on its cleaned time base."""
        parts = []
        for col in spec.column:
            values = _numeric_values(self.raw, col, key)
            t, tname = self._time_of(col, key, len(values))
            base = (len(t), float(t[0]), float(t[-1])) if len(t) else (0, 0.0, 0.0)
            if base not in self._checked_bases:
                self._checked_bases.add(base)
                self.warnings += check_time(self.file, tname, t, self.cmap.time.max_gap_s)
            self.warnings += check_finite(self.file, key, col, values)
            order = monotonic_order(t)
            si = (values[order] + spec.offset) * unit(spec.unit).scale
            parts.append(_Series(t[order], -si if spec.flip else si))
        if len(parts) == 1:
            return parts[0]
        t0 = parts[0].t
        if all(len(p.t) == len(t0) and np.array_equal(p.t, t0) for p in parts):
            return _Series(t0, np.mean([p.values for p in parts], axis=0))
        vals = [resample(p.t, p.values, t0) for p in parts]  # MDF: onto the first one's stamps
        return _Series(t0, np.mean(vals, axis=0))


def _to_contract(key: str, spec: ColumnSpec, s: _Series, vp: VehicleParams) -> tuple[str, _Series]:
    """Rename and rescale map keys that are not contract channels as such."""
    if key == ROAD_WHEEL_ANGLE:
        return "steering_wheel_angle", _Series(s.t, s.values * vp.steering_ratio)
    if key in WHEEL_SPEED_NAMES and unit(spec.unit).si == "m/s":
        return key, _Series(s.t, s.values / vp.wheel_radius_m)
    return key, s


def _read_one(path: Path, cmap: ChannelMap, vp: VehicleParams
              ) -> tuple[list[tuple[str, dict[str, np.ndarray]]], list[LogWarning]]:
    raw = read_log(path, cmap.reader, cmap.bag_fields)
    wanted = [(c, f"channels.{k}") for k, s in cmap.channels.items() for c in s.column]
    wanted += [(c, f"truth.{k}") for k, s in cmap.truth.items() for c in s.column]
    missing = [(c, k) for c, k in wanted if c not in raw.signals]
    if missing:
        raise _missing_column_error(raw, missing)
    if cmap.time.column is not None:
        wanted.append((cmap.time.column, "time.column"))
    for col, key in wanted:
        if col in raw.duplicates:
            where = ", ".join(str(i) for i in raw.duplicates[col])
            raise LogError(f"{path}: column {col!r} for {key} appears "
                           f"{len(raw.duplicates[col])} times in the file (columns {where}); "
                           "which one is meant cannot be told: rename the others in the file")
    reader = _LogReader(raw, cmap)
    series: dict[str, _Series] = {}
    for key, spec in cmap.channels.items():
        name, s = _to_contract(key, spec, reader.series(f"channels.{key}", spec), vp)
        series[name] = s
    truth = {key: reader.series(f"truth.{key}", spec) for key, spec in cmap.truth.items()}
    start = max(float(s.t[0]) for s in (*series.values(), *truth.values()) if len(s.t))
    end = min(float(s.t[-1]) for s in (*series.values(), *truth.values()) if len(s.t))
    grid = uniform_grid(start, end)
    if len(grid) < 2:
        raise LogError(f"{path}: fewer than two samples at 200 Hz in the time range its "
                       f"channels share ({start:.6g} to {end:.6g} s)")
    # First a plain resampling for the unit checks (they compare channels on one grid) ...
    cols = {"t": grid}
    for name in SENSOR_NAMES:
        if name in series:
            s = series[name]
            cols[name] = resample(s.t, s.values, grid, hold=name in HELD_CHANNELS)
    findings = _policy_checks(path, cmap, vp, reader, series, cols)
    for f in findings:  # marked samples are "no measurement": resampled across
        if f.action == "mark_missing" and f.mask is not None:
            s = series[f.channel]
            series[f.channel] = _Series(s.t, np.where(f.mask, np.nan, s.values))
    # ... then the contract's columns: low-passed below 100 Hz where the log is faster than
    # 200 Hz (after the glitches are out: a filter would smear them), then resampled.
    for name in SENSOR_NAMES:
        if name in series:
            s = series[name]
            held = name in HELD_CHANNELS
            v = s.values if held else anti_alias(s.t, s.values)
            cols[name] = resample(s.t, v, grid, hold=held)
    for name in TRUTH_NAMES:
        s = truth.get(name)
        cols[name] = (np.full(len(grid), np.nan) if s is None else
                      resample(s.t, anti_alias(s.t, s.values), grid))
    if "true_vy" not in truth and "true_sideslip" in truth:
        cols["true_vy"] = cols["true_vx"] * np.tan(cols["true_sideslip"])
    if "true_sideslip" not in truth and "true_vy" in truth and "true_vx" in truth:
        cols["true_sideslip"] = np.arctan2(cols["true_vy"], cols["true_vx"])
    if cmap.run.mu is not None:
        cols["mu"] = np.full(len(grid), cmap.run.mu)

    warnings = reader.warnings
    file = str(path)
    for f in findings:
        spec = cmap.channels.get(f.channel) or (cmap.channels.get(ROAD_WHEEL_ANGLE)
                                                if f.channel == "steering_wheel_angle" else None)
        label = spec.label if spec is not None else str(cmap.time.column or "")
        warnings.append(LogWarning(file, f.channel, label, f.describe()))
    # Value checks look only at what the cells use: a padding row left out by the segments
    # is no finding.
    for key, s in (("vx", series.get("vx")), ("true_vx", truth.get("true_vx"))):
        spec = cmap.channels.get(key) or cmap.truth.get(key)
        if s is not None and spec is not None:
            use = _used(cmap, s.t)
            warnings += check_speed_jumps(file, key, spec.label, s.t[use], s.values[use])
    if "yaw_rate" in cmap.channels:
        warnings += check_yaw_rate(file, cmap.channels["yaw_rate"].label,
                                   cmap.channels["yaw_rate"].unit, cols["yaw_rate"],
                                   cols.get("ay"), cols.get("vx"))
    return _cells(path, cmap, cols, warnings), warnings


#: Range limits of the policy checks: channel -> (limit from policy and vehicle [SI],
#: display unit, factor SI -> display unit).
def _limits(cmap: ChannelMap, vp: VehicleParams) -> dict[str, tuple[float, str, float]]:
    p = cmap.checks
    g = 9.80665
    return {"steering_wheel_angle": (vp.max_steering_wheel_angle_rad, "deg", 180 / np.pi),
            "yaw_rate": (np.radians(p.max_yaw_rate_deg_s), "deg/s", 180 / np.pi),
            "ay": (p.max_ay_g * g, "g", 1 / g)}


def _policy_checks(path: Path, cmap: ChannelMap, vp: VehicleParams, reader: _LogReader,
                   series: dict[str, _Series], cols: dict[str, np.ndarray]) -> list[Finding]:
    """Time unit, unit mix-ups, ranges and rates (see :mod:`study.logs.policy`).

    Findings whose policy is ``refuse`` raise :class:`LogError` here, before any estimate.
    """
    policy = cmap.checks
    found: list[Finding] = []
    if reader.t_common is not None:
        found += time_unit_findings(reader.t_common, cmap.time.unit, policy)
    wheelbase = vp.cog_to_front_axle_m + vp.cog_to_rear_axle_m
    found += unit_findings(cols, vp.steering_ratio, wheelbase, policy)
    wrong_unit = {f.channel for f in found if f.check == "units"}
    for name, (limit, label, scale) in _limits(cmap, vp).items():
        s = series.get(name)
        if s is None or name in wrong_unit:  # a wrong unit is one finding, not thousands
            continue
        out_of_range = range_findings(name, s.t, s.values, limit, label, scale, policy)
        found += out_of_range
        if name == "steering_wheel_angle":
            # A sample out of range is one finding, not two: the rate looks at the rest.
            rest = s.values if not out_of_range else np.where(out_of_range[0].mask, np.nan,
                                                              s.values)
            found += rate_findings(name, s.t, rest, np.radians(policy.max_steering_rate_deg_s),
                                   label, scale, policy)
    refused = [f for f in found if f.action == "refuse"]
    if refused:
        f = refused[0]
        raise LogError(f"{path}: {f.channel}: {f.describe()}; fix the map's unit, or set "
                       f"[checks] {f.check} = \"keep\" to import it as it is")
    return found


def _used(cmap: ChannelMap, t: np.ndarray) -> np.ndarray:
    """Mask of the time stamps [s] that some cell uses (all of them without segments)."""
    if not cmap.segments:
        return np.ones(len(t), dtype=bool)
    return np.any([(t >= s.start_s) & (t <= s.end_s) for s in cmap.segments], axis=0)


#: Shortest record scored as a cell [s] (20 samples at 200 Hz): the error over a few samples
#: is the estimators' start from rest, not their accuracy (a 20 ms log was scored as a cell).
MIN_CELL_S = 0.1


def _check_length(path: Path, what: str, n: int) -> None:
    """Refuse a cell shorter than :data:`MIN_CELL_S` (named with its length)."""
    if n < MIN_CELL_S * RATE_HZ:
        raise LogError(f"{path}: {what} holds {n} samples ({n / RATE_HZ:.3g} s at {RATE_HZ:g} "
                       f"Hz); a cell needs at least {MIN_CELL_S:g} s "
                       f"({int(MIN_CELL_S * RATE_HZ)} samples) to be scored")


def _cells(path: Path, cmap: ChannelMap, cols: dict[str, np.ndarray],
           warnings: list[LogWarning]) -> list[tuple[str, dict[str, np.ndarray]]]:
    grid = cols["t"]
    if not cmap.segments:
        _check_length(path, "the log", len(grid))
        return [("", cols)]
    out = []
    for i, seg in enumerate(cmap.segments):
        if seg.end_s < grid[0] or seg.start_s > grid[-1]:
            raise LogError(f"{path}: segments[{i}] {seg.name!r} ({seg.start_s} to {seg.end_s} "
                           f"s) lies outside the log ({grid[0]:.6g} to {grid[-1]:.6g} s)")
        step = 1.0 / RATE_HZ  # the grid starts up to one step after the log does
        if seg.start_s < grid[0] - step or seg.end_s > grid[-1] + step:
            warnings.append(LogWarning(str(path), "", "",
                                       f"segment {seg.name!r} ({seg.start_s} to {seg.end_s} s) "
                                       f"extends beyond the log ({grid[0]:.6g} to "
                                       f"{grid[-1]:.6g} s); cut to the log"))
        keep = (grid >= seg.start_s - 1e-9) & (grid <= seg.end_s + 1e-9)
        if np.sum(keep) < 2:
            raise LogError(f"{path}: segments[{i}] {seg.name!r} holds fewer than two samples")
        _check_length(path, f"segments[{i}] {seg.name!r}", int(np.sum(keep)))
        out.append((seg.name, {k: v[keep] for k, v in cols.items()}))
    return out


def _run_row(run_id: int, path: Path, segment: str, cmap: ChannelMap,
             cols: dict[str, np.ndarray]) -> dict:
    vx = cols["true_vx"]
    if not np.isfinite(vx).any() and "vx" in cols:
        vx = cols["vx"]
    speed = float(np.nanmean(vx)) * 3.6 if np.isfinite(vx).any() else np.nan
    mu = float(np.nanmean(cols["mu"])) if np.isfinite(cols["mu"]).any() else np.nan
    t = cols["t"]
    cell = f"{path.stem}/{segment}" if segment else path.stem
    return {"run_id": run_id, "cell": cell, "manoeuvre": cmap.run.manoeuvre, "direction": "",
            "speed_kmh": speed, "mu": mu, "seed": -1, "duration_s": float(t[-1] - t[0]),
            "cone_hits": -1, "log_file": str(path), "segment": segment,
            "t_start_s": float(t[0]), "t_end_s": float(t[-1])}


#: Share of a record's samples driven in reverse (vx below -REVERSE_SPEED_M_S) beyond which the
#: import says so: every classical estimator gates reversing as standstill (vy held at 0).
REVERSE_SHARE = 0.5
REVERSE_SPEED_M_S = 0.5


def _reverse_warning(path: Path, segment: str, cols: dict) -> list[LogWarning]:
    """A warning for a record driven mostly in reverse (its estimates would be vy = 0)."""
    vx = np.asarray(cols.get("vx", []), dtype=float)
    if not vx.size:
        return []
    share = float(np.mean(vx < -REVERSE_SPEED_M_S))
    if share <= REVERSE_SHARE:
        return []
    where = f"segment {segment!r}: " if segment else ""
    return [LogWarning(str(path), "vx", "",
                       f"{where}vx < -{REVERSE_SPEED_M_S} m/s on {100 * share:.0f} % of the "
                       "samples: driven in reverse, which every classical estimator treats as "
                       "standstill (vy held at 0): their errors there are the truth's own size "
                       "(check the sign of the speed channel in the map)")]


def import_logs(paths: Sequence[str | Path], channel_map: ChannelMap | str | Path,
                vehicle: VehicleParams | str | Path = "sedan_d") -> LogImport:
    """Read logs, map and convert their channels, resample to 200 Hz, build one dataset.

    Parameters
    ----------
    paths : sequence of path
        Log files (CSV, Parquet, MAT, MDF4, ROS 1 and ROS 2 bags); all read with the same
        map.
    channel_map : ChannelMap or path
        The map, or its TOML file.
    vehicle : VehicleParams, str or Path
        The logged vehicle (preset or TOML): its steering ratio converts a road-wheel angle,
        its wheel radius a linear wheel speed.

    Returns
    -------
    LogImport

    Raises
    ------
    LogError
        A file is unreadable, empty, not of its declared format, lacks a mapped column (a
        bag: topic or field), or has a non-numeric one (the message names the file and the
        column); a map of columns on a bag, or of topics on a file with columns.
    vehicle.config.ConfigError
        The map or the vehicle file is invalid.
    """
    if not paths:
        raise LogError("no log file given")
    cmap = channel_map if isinstance(channel_map, ChannelMap) else load_map(channel_map)
    vp = vehicle if isinstance(vehicle, VehicleParams) else load_vehicle(vehicle)
    rows, frames, warnings = [], [], []
    for path in map(Path, paths):
        cells, found = _read_one(path, cmap, vp)
        warnings += found
        for segment, cols in cells:
            run_id = len(rows)
            rows.append(_run_row(run_id, path, segment, cmap, cols))
            warnings += _reverse_warning(path, segment, cols)
            frame = pd.DataFrame(cols)
            frame.insert(0, "run_id", np.int64(run_id))
            frames.append(frame)
    names = [r["cell"] for r in rows]
    for r in rows:  # two logs of one name in different folders: keep their cells apart
        if names.count(r["cell"]) > 1:
            r["cell"] = f"{r['cell']}#{r['run_id']}"
    samples = pd.concat(frames, ignore_index=True)
    samples["run_id"] = samples["run_id"].astype(np.int64)
    if not cmap.has_truth_vy:
        warnings.append(LogWarning(cmap.source, "true_vy", "",
                                   "the map gives no lateral-velocity truth (truth.true_vy, or "
                                   "truth.true_sideslip with truth.true_vx): estimates only, "
                                   "no error metrics"))
    attrs = {"source": "logs", "logs": [str(p) for p in paths], "map": cmap.source,
             "checks": {k: getattr(cmap.checks, k) for k in
                        ("range", "rate", "units", "time_unit", "max_steering_rate_deg_s",
                         "max_yaw_rate_deg_s", "max_ay_g")},
             "vehicle": vp.name, "log_channels": list(cmap.sensor_channels),
             "has_truth": cmap.has_truth_vy, "warnings": [str(w) for w in warnings]}
    dataset = Dataset(runs=pd.DataFrame(rows), samples=samples, attrs=attrs)
    return LogImport(dataset=dataset, warnings=tuple(warnings),
                     channels=cmap.sensor_channels, has_truth=cmap.has_truth_vy)
