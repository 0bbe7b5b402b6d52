"""Training orchestration of ``study train``: dataset in, checkpoint with its provenance out.

The command line (:func:`study.cli.train`) parses options and shows progress; this module
loads the dataset, runs :func:`estimators.lstm.train.train`, and writes the checkpoint with
everything that identifies what it learned from: the dataset's hash and attributes, the
training-data fingerprint (:mod:`study.fingerprint`, compared with a tolerance across
machines), the command that reproduces it and the package version.
"""

from __future__ import annotations

import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from estimators.learned.estimator import WindowNetEstimator
from estimators.learned.train import fit_checkpoint, load_config
from estimators.lstm.checkpoint import save_checkpoint
from estimators.registry import make
from study.fingerprint import CHECKPOINT_KEY, data_fingerprint
from study.provenance import git_commit
from vehicle.dataset import dataset_hash, load_dataset
from vehicle.errors import ArgumentParser, guarded_main


def package_version() -> str:
    """The installed toolkit's version (``unknown`` when run from a bare source tree)."""
    try:
        return version("lateral-velocity-toolkit")
    except PackageNotFoundError:
        return "unknown"


def train_checkpoint(data: str | Path, out: str | Path, config: Any, *, command: str,
                     device: str = "auto", work_dir: str | Path | None = None,
                     hooks: Any = None) -> tuple[Path, dict[str, Any]]:
    """Train an LSTM on a dataset folder and write ``OUT.safetensors`` + ``OUT.json``.

    Parameters
    ----------
    data : path
        Dataset folder (``study simulate``).
    out : path
        Checkpoint stem.
    config : estimators.lstm.config.TrainConfig
        Architecture and protocol.
    command : str
        The command line that reproduces this run (recorded in the JSON).
    device : str
        torch device (``auto``: CUDA when present).
    work_dir : path, optional
        Per-epoch state for resuming (default ``OUT.work``).
    hooks : estimators.lstm.train.Hooks, optional
        Progress callbacks.

    Returns
    -------
    path : Path
        The checkpoint written.
    meta : dict
        Its metadata (losses, epochs, dataset, fingerprint, ...).

    Raises
    ------
    FileNotFoundError, ValueError
        The dataset folder is missing or invalid.
    estimators.lstm.train.TrainingError
        Training cannot run.
    """
    from estimators.lstm.train import train as run_training

    data, out = Path(data), Path(out)
    t0 = time.perf_counter()
    ds = load_dataset(data)
    digest = ds.attrs.get("hash") or dataset_hash(ds)
    work = Path(work_dir) if work_dir is not None else out.with_name(out.name + ".work")
    result = run_training(ds.samples, config, dataset_hash=digest, work_dir=work,
                          device=device, hooks=hooks)
    generator = {k: ds.attrs[k] for k in ("grid", "vehicle", "sensors") if k in ds.attrs}
    meta = dict(result.metadata, package_version=package_version(),
                dataset=dict(result.metadata["dataset"], path=str(data), attrs=ds.attrs),
                command=command, wall_seconds_this_invocation=time.perf_counter() - t0)
    meta[CHECKPOINT_KEY] = data_fingerprint(ds.samples, n_runs=len(ds.runs),
                                            generator=generator)
    return save_checkpoint(out, result.weights, meta), meta


# --- learned window estimators (estimators.learned) ---------------------------------------------
def combined_samples(folders: list[str | Path]) -> tuple[Any, str, list[dict[str, Any]]]:
    """The samples of one or more dataset folders as one table, run ids made unique.

    Returns
    -------
    samples : DataFrame
        Runs of folder ``k`` keep their order; their ids are offset past those of folder
        ``k - 1`` (so two folders' runs never merge in a run-level split).
    digest : str
        The dataset hash for one folder; for several, SHA-256 of their hashes in order.
    sources : list of dict
        Per folder: path, hash, run and sample counts, attributes.
    """
    import hashlib

    import pandas as pd

    if not folders:
        raise ValueError("data: at least one dataset folder is needed, got none")
    parts, sources, offset = [], [], 0
    for folder in folders:
        ds = load_dataset(Path(folder))
        digest = ds.attrs.get("hash") or dataset_hash(ds)
        s = ds.samples.copy()
        ids = s["run_id"].to_numpy()
        s["run_id"] = ids - ids.min() + offset if len(ids) else ids
        offset = int(s["run_id"].max()) + 1 if len(s) else offset
        parts.append(s)
        sources.append({"path": str(folder), "hash": digest, "n_runs": int(len(ds.runs)),
                        "n_samples": int(len(ds.samples)),
                        "attrs": {k: v for k, v in ds.attrs.items()
                                  if k in ("vehicle", "grid", "sensors", "data_campaign",
                                           "data_campaign_seed", "package_version")}})
    if len(parts) == 1:
        return parts[0], sources[0]["hash"], sources
    joined = hashlib.sha256(",".join(src["hash"] for src in sources).encode()).hexdigest()
    return pd.concat(parts, ignore_index=True), joined, sources


def train_learned_checkpoint(data: list[str | Path], out: str | Path, config_ref: str, *,
                             command: str, work_dir: str | Path | None = None,
                             overrides: dict[str, Any] | None = None, log: Any = None
                             ) -> tuple[Path, dict[str, Any]]:
    """Train a learned window estimator (:mod:`estimators.learned.train`) on dataset folders.

    Parameters
    ----------
    data : list of path
        Dataset folders (``study simulate`` or ``python -m study.training_data``), joined.
    out : path
        Checkpoint stem (``OUT.safetensors`` + ``OUT.json``).
    config_ref : str
        Shipped configuration name (``estimators/learned/data/configs/NAME.toml``) or a TOML.
    command : str
        The command that reproduces the run (recorded).
    work_dir : path, optional
        Resumable state (default ``OUT.work``).
    overrides : dict, optional
        Configuration fields replaced (``budget_s``, ``max_epochs``, ``seed``, ``members``).
    log : callable, optional
        ``log(str)`` per epoch.

    Returns
    -------
    path : Path
    meta : dict
        Provenance as written: the trainer's (dataset hash, split, epochs, losses, history,
        held-out metrics) plus package version, commit, the source datasets and the
        training-data fingerprint.
    """
    config = load_config(config_ref, **(overrides or {}))
    samples, digest, sources = combined_samples(list(data))
    out = Path(out)
    work = Path(work_dir) if work_dir is not None else out.with_name(out.name + ".work")
    t0 = time.perf_counter()
    extra = {"package_version": package_version(), "commit": git_commit(),
             "config_name": str(config_ref), "data_sources": sources,
             CHECKPOINT_KEY: data_fingerprint(samples, n_runs=int(samples["run_id"].nunique()),
                                              generator={"sources": [s["path"]
                                                                     for s in sources]})}
    path, meta = fit_checkpoint(samples, digest, config, out, work_dir=work, command=command,
                                extra=extra, log=log)
    meta["wall_seconds_this_invocation"] = time.perf_counter() - t0
    return path, meta


# --- selection on a validation set (never the test manoeuvres) ---------------------------------
#: Samples slower than this are not scored (the study's default speed gate) [m/s].
SELECTION_MIN_SPEED_M_S = 5.0 / 3.6
#: The first seconds of every record are not scored (the reference study's warm-up: the
#: records' straight run-in) [s].
SELECTION_WARMUP_S = 2.0


def validation_scores(candidates: dict[str, str], data: list[str | Path], *,
                      warmup_s: float = SELECTION_WARMUP_S) -> tuple[Any, Any]:
    """Score candidate estimators on validation datasets, run by run, as ``run`` gives them.

    Parameters
    ----------
    candidates : dict
        Label -> registered estimator name, or ``checkpoint:PATH`` for a learned checkpoint
        (any :class:`estimators.learned.estimator.WindowNetEstimator` file).
    data : list of path
        Validation dataset folders (``python -m study.training_data sedan_val ...``).
    warmup_s : float
        Initial time of each record left out of the score [s].

    Returns
    -------
    per_run : DataFrame
        ``label``, ``source``, ``run_id``, ``manoeuvre``, ``speed_kmh``, ``mu``,
        ``rmse_m_s`` (vy against ``true_vy`` over the samples at ``true_vx`` >=
        :data:`SELECTION_MIN_SPEED_M_S`, after the first ``warmup_s`` of the record).
    summary : DataFrame
        Per label: ``mean_rmse_m_s`` (mean over runs: the selection score), ``pooled_rmse_m_s``
        and the mean per manoeuvre, sorted by the score.
    """
    import numpy as np
    import pandas as pd

    rows = []
    for folder in data:
        ds = load_dataset(Path(folder))
        runs = ds.runs.set_index("run_id")
        for label, ref in candidates.items():
            est = (WindowNetEstimator(ref.removeprefix("checkpoint:"))
                   if ref.startswith("checkpoint:") else make(ref))
            cols = ["t", *est.required_channels]
            for run_id, g in ds.samples.groupby("run_id", sort=True):
                vy = est.run(g.loc[:, cols])["vy"].to_numpy()
                t = g["t"].to_numpy()
                keep = (g["true_vx"].to_numpy() >= SELECTION_MIN_SPEED_M_S) & (
                    t >= t[0] + warmup_s)
                err = vy[keep] - g["true_vy"].to_numpy()[keep]
                if not np.all(np.isfinite(err)):
                    raise ValueError(f"{label}: non-finite vy on run {run_id} of {folder}")
                r = runs.loc[run_id]
                rows.append({"label": label, "source": str(folder), "run_id": int(run_id),
                             "manoeuvre": r["manoeuvre"], "speed_kmh": float(r["speed_kmh"]),
                             "mu": float(r["mu"]), "n": int(keep.sum()),
                             "sse": float(np.sum(err ** 2)),
                             "rmse_m_s": float(np.sqrt(np.mean(err ** 2)))})
    per_run = pd.DataFrame(rows)
    g = per_run.groupby("label")
    summary = pd.DataFrame({"mean_rmse_m_s": g["rmse_m_s"].mean(),
                            "pooled_rmse_m_s": np.sqrt(g["sse"].sum() / g["n"].sum())})
    by_m = per_run.pivot_table(index="label", columns="manoeuvre", values="rmse_m_s",
                               aggfunc="mean")
    summary = summary.join(by_m).sort_values("mean_rmse_m_s")
    return per_run.drop(columns=["sse"]), summary


@guarded_main
def _select_main(argv: list[str] | None = None) -> int:
    """``python -m study.training select --data DIR LABEL=REF ...``: validation scores."""
    p = ArgumentParser(prog="python -m study.training select",
                                description="Score candidates on validation datasets.")
    p.add_argument("candidates", nargs="+", help="LABEL=NAME or LABEL=checkpoint:PATH")
    p.add_argument("--data", action="append", required=True, help="validation dataset folder")
    p.add_argument("--out", default=None, help="CSV of the summary (per-run table beside it)")
    args = p.parse_args(argv)
    cands = {}
    for item in args.candidates:
        label, sep, ref = item.partition("=")
        if not sep:
            p.error(f"candidate {item!r}: expected LABEL=NAME or LABEL=checkpoint:PATH")
        cands[label] = ref
    per_run, summary = validation_scores(cands, args.data)
    print(summary.to_string(float_format=lambda v: f"{v:.4f}"))
    if args.out:
        summary.to_csv(args.out)
        per_run.to_csv(Path(args.out).with_suffix(".runs.csv"), index=False)
    return 0


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] == ["select"]:
        raise SystemExit(_select_main(sys.argv[2:]))
    raise SystemExit("usage: python -m study.training select ...")
