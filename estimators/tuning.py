"""Tuning of the Gaussian filters' process noise by maximum likelihood, on streams.

Rule: the process-noise spectral densities ``q`` (one per :class:`estimators.model.State`) are
chosen to minimise the negative log-likelihood of the filter's innovations summed over the
training streams,

    NLL(q) = sum_k 0.5 (m_k log 2 pi + log det S_k + nu_k' S_k^-1 nu_k),

with the filter run as it runs in use (gate on, R adapted from the innovations; ``m_k`` the
channels accepted at step ``k``). It needs no truth: the same rule tunes a filter on a user's
own logs (:meth:`estimators.gaussian.GaussianFilter.fit`). The search is a coordinate descent
in ``log q`` (factors :data:`FACTORS`, :data:`SWEEPS` sweeps), from the prior file.

The result is written as a noise file (:mod:`estimators.noise`) with its provenance::

    python -m estimators.tuning DATASET_FOLDER --estimator ekf --vehicle sedan_d \\
        --out estimators/data/tuning/ekf.toml

``DATASET_FOLDER`` is a dataset on disk (``runs.parquet`` + ``samples.parquet``, the data
contract); this module reads it with pandas and never imports the simulator.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import pandas as pd

from estimators.checkpoint_io import write_text
from estimators.model import STATE_NAMES
from estimators.noise import FilterNoise, load_noise
from vehicle.channels import SENSOR_NAMES, TRUTH_NAMES
from vehicle.config import ConfigError, to_mapping
from vehicle.errors import ArgumentParser, guarded_main

#: Multiplicative steps tried on each density.
FACTORS: tuple[float, ...] = (0.1, 0.3, 3.0, 10.0)
#: Coordinate-descent sweeps over the five densities.
SWEEPS = 4
#: Fields of :class:`FilterNoise` holding the process densities, in State order.
PROCESS_FIELDS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(FilterNoise) if f.name.startswith("process_"))


def read_dataset(folder: str | Path) -> tuple[list[pd.DataFrame], list[pd.DataFrame]]:
    """Streams (``t`` + sensor channels) and truths of every run of a dataset folder."""
    folder = Path(folder)
    samples = pd.read_parquet(folder / "samples.parquet")
    if "run_id" not in samples.columns:
        raise ValueError(f"{folder}: samples.parquet has no run_id column")
    sensors = [c for c in SENSOR_NAMES if c in samples.columns]
    truth = [c for c in TRUTH_NAMES if c in samples.columns]
    streams, truths = [], []
    for _, run in samples.groupby("run_id", sort=True):
        run = run.sort_values("t")
        streams.append(run[["t", *sensors]].reset_index(drop=True))
        truths.append(run[["t", *truth]].reset_index(drop=True))
    return streams, truths


def negative_log_likelihood(make: Callable[[FilterNoise], object], noise: FilterNoise,
                            streams: Sequence[pd.DataFrame]) -> tuple[float, float]:
    """Summed NLL of the innovations and the mean NIS per channel over ``streams``.

    ``make(noise)`` builds the filter (a :class:`estimators.gaussian.GaussianFilter`).
    """
    nll, nis, dof = 0.0, 0.0, 0
    for stream in streams:
        est = make(noise)
        est.run(stream)
        nll += est.nll_
        nis += est.nis_sum_
        dof += est.nis_dof_sum_
    return nll, (nis / dof if dof else math.nan)


def tune_process_noise(make: Callable[[FilterNoise], object], prior: FilterNoise,
                       streams: Sequence[pd.DataFrame], *, factors: Iterable[float] = FACTORS,
                       sweeps: int = SWEEPS, log: Callable[[str], None] | None = None
                       ) -> tuple[FilterNoise, dict[str, float]]:
    """Maximum-likelihood process noise (coordinate descent in ``log q``).

    Returns
    -------
    noise : FilterNoise
        ``prior`` with the tuned densities.
    summary : dict
        ``nll_prior``, ``nll``, ``nis_per_channel_prior``, ``nis_per_channel``.
    """
    factors = tuple(factors)
    best = prior
    best_nll, best_nis = negative_log_likelihood(make, best, streams)
    summary = {"nll_prior": best_nll, "nis_per_channel_prior": best_nis}
    for sweep in range(sweeps):
        improved = False
        for name in PROCESS_FIELDS:
            for factor in factors:
                trial = dataclasses.replace(best, **{name: getattr(best, name) * factor})
                nll, nis = negative_log_likelihood(make, trial, streams)
                if nll < best_nll:
                    best, best_nll, best_nis, improved = trial, nll, nis, True
            if log:
                log(f"sweep {sweep + 1} {name} = {getattr(best, name):.3g}: NLL {best_nll:.1f}")
        if not improved:
            break
    summary.update(nll=best_nll, nis_per_channel=best_nis)
    return best, summary


def noise_to_toml(noise: FilterNoise, header: str = "") -> str:
    """TOML text of a noise file (round-trips through :func:`estimators.noise.load_noise`)."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    for key, value in to_mapping(noise).items():
        lines.append(f"{key} = {json.dumps(value) if isinstance(value, str) else repr(value)}")
    return "\n".join(lines) + "\n"


@guarded_main
def main(argv: Sequence[str] | None = None) -> int:
    """Command line: tune one filter on a dataset folder and write its noise file."""
    ap = ArgumentParser(prog="python -m estimators.tuning", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", help="dataset folder (runs.parquet + samples.parquet)")
    ap.add_argument("--estimator", default="ekf", help="registered Gaussian filter")
    ap.add_argument("--vehicle", default="sedan_d", help="estimator vehicle name or TOML")
    ap.add_argument("--prior", default="default", help="noise file to start from")
    ap.add_argument("--out", help="write the tuned noise file here (else print it); an "
                    "existing file only with --force")
    ap.add_argument("--force", action="store_true", help="replace an existing --out file")
    ap.add_argument("--label", default=None, help="dataset label for the provenance")
    args = ap.parse_args(argv)
    if args.out and Path(args.out).exists() and (Path(args.out).is_dir() or not args.force):
        raise ConfigError(f"--out: {args.out} exists; give a new file (or --force to replace "
                          "a file)")
    streams, _ = read_dataset(args.dataset)

    def make(noise: FilterNoise):
        return make(args.estimator, vehicle=args.vehicle, noise=noise)

    tuned, summary = tune_process_noise(make, load_noise(args.prior), streams, log=print)
    label = args.label or Path(args.dataset).name
    source = (f"tuned: maximum likelihood of the innovations ({args.estimator}, vehicle "
              f"{args.vehicle!r}) on {len(streams)} runs of {label!r}, from prior "
              f"{args.prior!r}")
    header = (f"Process noise of {args.estimator} tuned by maximum likelihood "
              "(estimators.tuning).\n"
              f"Regenerate: python -m estimators.tuning DATASET --estimator {args.estimator} "
              f"--vehicle {args.vehicle} --prior {args.prior} --out THIS_FILE\n"
              f"NLL {summary['nll_prior']:.1f} -> {summary['nll']:.1f}; mean NIS per channel "
              f"{summary['nis_per_channel_prior']:.3f} -> {summary['nis_per_channel']:.3f}")
    text = noise_to_toml(dataclasses.replace(tuned, source=source), header)
    if args.out:
        write_text(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["FACTORS", "PROCESS_FIELDS", "STATE_NAMES", "negative_log_likelihood",
           "noise_to_toml", "read_dataset", "tune_process_noise"]
