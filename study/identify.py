"""Identify the estimators' vehicle parameters from a simulated training grid (or a dataset).

``python -m study.identify --grid train --vehicle sedan_d --write`` simulates the reference
J-turn training grid with the plant preset, fits the single-track model to it
(:func:`estimators.identify.identify_single_track`) and writes
``estimators/data/vehicles/<vehicle>.toml``: the fair default of every model-based estimator
(the learned estimators are trained on the same grid). Only what a weighbridge and a steering
rig measure (mass, CoG position, yaw inertia, steering ratio, track, CoG height, maximum
steering angle) is taken from the preset; axle stiffnesses, peak friction and shape are fitted,
starting from generic values (axle stiffness 10 x the static axle load per rad, peak 1.0,
shape 1.3), never from the plant's tyre. ``--data DIR`` fits a dataset folder instead (e.g. a
user's logs with a reference, in the data-contract layout). Errors are one line
(``--debug`` for the traceback); ``--out`` never replaces an existing file without ``--force``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from estimators.identify import REQUIRED, IdentificationError, identify_single_track
from estimators.params import G_M_S2, SingleTrackParams, single_track_to_toml
from study.atomic import write_text_atomic
from study.cache import dataset_key
from study.outdir import check_out_file
from vehicle.config import ConfigError
from vehicle.dataset import load_dataset
from vehicle.errors import ArgumentParser, guarded_main
from vehicle.grids import grid
from vehicle.params import VehicleParams, load_vehicle
from vehicle.sensors import load_sensor_spec
from vehicle.simulate import DEFAULT_DT_S, simulate

_VEHICLES_DIR = Path(__file__).resolve().parent.parent / "estimators" / "data" / "vehicles"


def measured_base(p: VehicleParams) -> SingleTrackParams:
    """What is measured on the car, plus generic starting values for what is fitted."""
    a, b = p.cog_to_front_axle_m, p.cog_to_rear_axle_m
    w = p.mass_kg * G_M_S2
    return SingleTrackParams(
        mass_kg=p.mass_kg,
        yaw_inertia_kgm2=p.yaw_inertia_kgm2,
        cog_to_front_axle_m=a,
        cog_to_rear_axle_m=b,
        steering_ratio=p.steering_ratio,
        cornering_stiffness_front_n_rad=10.0 * w * b / (a + b),
        cornering_stiffness_rear_n_rad=10.0 * w * a / (a + b),
        peak_friction=1.0,
        tyre_shape=1.3,
        track_m=0.5 * (p.track_front_m + p.track_rear_m),
        cog_height_m=p.cog_height_m,
        max_steering_wheel_angle_rad=p.max_steering_wheel_angle_rad,
    )


def check_reference(samples, where: str) -> None:
    """Refuse, with one line, samples the fit cannot use: a missing or non-finite channel.

    Raises
    ------
    vehicle.config.ConfigError
        A column of :data:`estimators.identify.REQUIRED` is missing, or holds NaN or inf
        (named with the count and the first run that has them).
    """
    missing = [c for c in REQUIRED if c not in samples.columns]
    if missing:
        raise ConfigError(f"{where}: no {', '.join(missing)} column; identification needs the "
                          f"reference channels {', '.join(REQUIRED)}")
    for col in REQUIRED:
        bad = ~np.isfinite(samples[col].to_numpy(dtype=float))
        if bad.any():
            run = samples["run_id"].to_numpy()[bad][0] if "run_id" in samples else "?"
            raise ConfigError(f"{where}: {col} has {int(bad.sum())} non-finite value(s) "
                              f"(NaN or inf; first in run {run}); expected finite values "
                              "throughout: drop or repair those samples")


def identify_dataset(ds, base: SingleTrackParams, source: str):
    """Fit ``base`` to every run of a dataset (road friction from ``runs.mu`` when known).

    Raises
    ------
    estimators.identify.IdentificationError
        The records cannot be fitted (too few or unsuitable samples).
    """
    runs = ds.runs
    records, mus = [], []
    for run_id, rec in ds.samples.groupby("run_id", sort=True):
        records.append(rec)
        row = runs[runs["run_id"] == run_id]
        mu = float(row["mu"].iloc[0]) if "mu" in row and len(row) else math.nan
        mus.append(mu if math.isfinite(mu) else 1.0)
    try:
        res = identify_single_track(records, base, mu=mus)
    except IdentificationError:
        raise
    except ValueError as exc:  # the optimiser's own words (e.g. a start outside the bounds)
        raise IdentificationError(
            f"the records cannot be fitted ({exc}): {len(records)} record(s), "
            f"{sum(len(r) for r in records)} samples; the axle forces and slip angles they "
            "imply disagree in sign (steering or vy sign convention?) or lack a linear range"
        ) from None
    return res, res.params.with_(source=source)


@guarded_main
def main(argv: list[str] | None = None) -> int:
    ap = ArgumentParser(prog="python -m study.identify", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="sedan_d", help="plant preset (measured quantities)")
    ap.add_argument("--grid", default="train", help="simulated grid to fit (default: train)")
    ap.add_argument("--data", default=None, help="fit this dataset folder instead of a grid")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--write", action="store_true",
                    help="write estimators/data/vehicles/<vehicle>.toml")
    ap.add_argument("--out", default=None, help="write the TOML here instead (an existing "
                    "file only with --force)")
    ap.add_argument("--force", action="store_true", help="replace an existing --out file")
    ap.add_argument("--debug", action="store_true", help="show the traceback of an error")
    args = ap.parse_args(argv)

    out = Path(args.out) if args.out else (_VEHICLES_DIR / f"{args.vehicle}.toml"
                                           if args.write else None)
    if args.out:  # --write regenerates the shipped file: replacing it is what it is for
        check_out_file(out, force=args.force)
    vp = load_vehicle(args.vehicle)
    base = measured_base(vp)
    if args.data:
        if not Path(args.data).is_dir():
            raise ConfigError(f"--data: {args.data} is not a folder; expected a dataset folder "
                              "(runs.parquet, samples.parquet)")
        ds = load_dataset(args.data)
        check_reference(ds.samples, f"--data {args.data}")
        what = f"dataset {args.data} (hash {ds.attrs.get('hash', '?')})"
    else:
        scenarios = grid(args.grid)
        spec = load_sensor_spec("default")
        ds = simulate(scenarios, vehicle=vp, sensors=spec, workers=args.workers)
        key = dataset_key(scenarios, vp, spec, DEFAULT_DT_S)
        what = f"grid {args.grid!r} ({len(scenarios)} runs; dataset key {key[:16]})"
    source = (f"identified from {what} with plant preset {args.vehicle!r} "
              f"(measured: mass, CoG, yaw inertia, steering ratio)")
    res, params = identify_dataset(ds, base, source)
    cmd = "python -m study.identify " + " ".join(argv if argv is not None else sys.argv[1:])
    header = (f"Single-track parameters of {args.vehicle!r}, identified from data.\n"
              f"Generated by `{cmd.strip()}`; do not edit.\n"
              f"Fit: {res.n_samples} samples, RMS residual ay {res.rms_ay_residual_m_s2:.3f} "
              f"m/s^2, yaw acceleration {res.rms_yaw_acc_residual_rad_s2:.4f} rad/s^2.")
    text = single_track_to_toml(params, header=header)
    if out is None:
        print(text, end="")
    else:
        write_text_atomic(text, out)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
