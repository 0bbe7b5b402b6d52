"""Datasets: the :class:`Dataset` type and its folders on disk (``runs.parquet`` and
``samples.parquet``, the data contract).

This module loads neither the plant nor the simulator (a log reader needs only the type and
the files); :mod:`vehicle.simulate` re-exports :class:`Dataset`.

Writes are atomic: files go to a temporary folder beside the target, which is renamed into
place only when complete, so an interruption never leaves a half-written dataset.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from vehicle.channels import SENSOR_NAMES, TRUTH_NAMES


@dataclass
class Dataset:
    """A simulated dataset in the data-contract layout.

    Attributes
    ----------
    runs : pandas.DataFrame
        One row per run: ``run_id``, the scenario fields, ``cone_hits`` (-1 when not a DLC).
    samples : pandas.DataFrame
        One row per 200 Hz sample: ``run_id``, ``t``, sensor columns, truth columns.
    attrs : dict
        Provenance (vehicle preset, sensor spec, integration step, package version).
    """

    runs: pd.DataFrame
    samples: pd.DataFrame
    attrs: dict = field(default_factory=dict)

    def stream(self, run_id: int) -> pd.DataFrame:
        """The samples of one run (sensor and truth columns), index reset."""
        s = self.samples[self.samples["run_id"] == run_id]
        if s.empty:
            raise KeyError(f"run_id {run_id} not in dataset (0..{len(self.runs) - 1})")
        return s.reset_index(drop=True)


RUNS_FILE = "runs.parquet"
SAMPLES_FILE = "samples.parquet"
META_FILE = "dataset.json"


def _column_bytes(col: pd.Series) -> bytes:
    # The column's own bytes, not pandas' hash_pandas_object: that one gives different hashes
    # of the same values under pandas 2 and 3, so a recorded hash would not hold elsewhere.
    kind = col.dtype.kind if isinstance(col.dtype, np.dtype) else "O"
    if kind in "biuf":
        values = col.to_numpy()
        return kind.encode() + values.astype(values.dtype.newbyteorder("<")).tobytes()
    text = "\x1f".join("\x00" if pd.isna(v) else str(v) for v in col.tolist())
    return b"S" + text.encode()


def dataset_hash(ds: Dataset) -> str:
    """SHA-256 of the dataset's content (runs and samples, column order fixed), hex.

    The hash is of each column's name, kind and little-endian values (text as UTF-8), so it is
    the same under any pandas version; simulated records may still differ in the last digit on
    another CPU (:mod:`study.fingerprint` identifies data across machines).
    """
    h = hashlib.sha256()
    for df in (ds.runs, ds.samples):
        for name in df.columns:
            h.update(f"{name}\x1e".encode())
            h.update(hashlib.sha256(_column_bytes(df[name])).digest())
    return h.hexdigest()


def _umask() -> int:
    # os.umask can only be read by setting it: set and restore at once.
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: The files of a dataset folder: the only entries :func:`save_dataset` replaces.
DATASET_FILES = (RUNS_FILE, SAMPLES_FILE, META_FILE)


def save_dataset(ds: Dataset, folder: str | Path) -> Path:
    """Write ``ds`` to ``folder`` atomically (replacing an existing dataset there).

    Only a new folder, an empty one or a dataset folder (one with ``dataset.json``) holding
    nothing but the dataset's files is written; anything else is refused before any work, and
    nothing of the user's is moved or deleted. A symbolic link is followed: the dataset is
    written where it points, and the link stays. The folder gets the ordinary permissions
    (``0777 & ~umask``).

    Returns
    -------
    Path
        The dataset folder (where a link points, for a link).

    Raises
    ------
    FileExistsError
        ``folder`` is a file, a non-empty folder that is not a dataset, or a dataset folder
        that also holds other files (they would be lost when it is replaced).
    """
    folder = Path(folder)
    if folder.is_symlink():
        # Renaming the link away would put a real folder in its place and strand the target.
        folder = folder.resolve()
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{folder}: is a file; expected a new folder, an empty one or a "
                              "dataset folder")
    if folder.is_dir() and any(folder.iterdir()):
        if not (folder / META_FILE).is_file():
            raise FileExistsError(f"{folder}: is not empty and is not a dataset folder (no "
                                  f"{META_FILE}); refusing to replace it")
        foreign = sorted(p.name for p in folder.iterdir() if p.name not in DATASET_FILES)
        if foreign:
            raise FileExistsError(f"{folder}: is a dataset folder that also holds "
                                  f"{', '.join(foreign)} (not the dataset's files); refusing "
                                  "to replace it, as they would be lost")
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; a dataset is an ordinary folder
        ds.runs.to_parquet(tmp / RUNS_FILE, index=False)
        # Samples are floats that hardly repeat: pyarrow's default dictionary encoding of
        # every column made the write about twice as slow for nothing.
        ds.samples.to_parquet(tmp / SAMPLES_FILE, index=False, use_dictionary=False)
        meta = dict(ds.attrs, hash=dataset_hash(ds), n_runs=len(ds.runs),
                    n_samples=len(ds.samples))
        (tmp / META_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True))
        if folder.exists() and any(folder.iterdir()):
            # A name of our own for the old dataset: never one a user may have.
            old = folder.with_name(f".{folder.name}.old-{uuid.uuid4().hex}")
            os.replace(folder, old)
            os.replace(tmp, folder)
            shutil.rmtree(old)
        else:
            os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def load_dataset(folder: str | Path) -> Dataset:
    """Read a dataset folder written by :func:`save_dataset` (or any tool following the contract).

    Raises
    ------
    FileNotFoundError
        If the folder or one of its parquet files is missing.
    ValueError
        If ``run_id`` or ``t`` is missing, no sensor column is present, or a column is not in
        the data contract (named in the message).
    """
    folder = Path(folder)
    for name in (RUNS_FILE, SAMPLES_FILE):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder / name}: missing (not a dataset folder?)")
    runs = pd.read_parquet(folder / RUNS_FILE)
    samples = pd.read_parquet(folder / SAMPLES_FILE)
    for col in ("run_id", "manoeuvre", "speed_kmh", "mu", "seed"):
        if col not in runs.columns:
            raise ValueError(f"{folder / RUNS_FILE}: missing column {col!r}")
    for col in ("run_id", "t"):
        if col not in samples.columns:
            raise ValueError(f"{folder / SAMPLES_FILE}: missing column {col!r}")
    # A simulated dataset has every channel; one imported from a log may lack some sensors
    # (estimators needing them are skipped) but must have at least one.
    if not any(c in samples.columns for c in SENSOR_NAMES):
        raise ValueError(f"{folder / SAMPLES_FILE}: no sensor column; expected some of "
                         f"{', '.join(SENSOR_NAMES)}")
    known = {"run_id", "t", *SENSOR_NAMES, *TRUTH_NAMES}
    unknown = sorted(set(samples.columns) - known)
    if unknown:
        raise ValueError(f"{folder / SAMPLES_FILE}: unknown column {unknown[0]!r} (not in the "
                         "data contract, vehicle/channels.py)")
    meta_path = folder / META_FILE
    attrs = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    return Dataset(runs=runs, samples=samples, attrs=attrs)
