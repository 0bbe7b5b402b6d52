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
    from estimators.lstm.checkpoint import save_checkpoint
    from estimators.lstm.train import train as run_training
    from study.fingerprint import CHECKPOINT_KEY, data_fingerprint
    from vehicle.dataset import dataset_hash, load_dataset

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
