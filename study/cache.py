"""The study cache: content-addressed datasets and estimates, written atomically.

Layout under the cache folder (by default ``<out>/.cache``)::

    datasets/<key>/          a dataset folder (vehicle.dataset.save_dataset, itself atomic)
    estimates/<key>.parquet  one estimator's estimate of one cell, metadata in the schema

A dataset's key hashes everything its content depends on: the scenarios, the full vehicle and
sensor parameter sets (not just their names, so an edited preset is a new dataset) and the
simulator's source code. An estimate's key hashes the estimator's class, its parameters, its
source code, its ``provenance()`` (e.g. a checkpoint hash) where it has one, and the dataset hash
and run of the stream. A key that exists is complete: files are renamed into place only when
fully written, so an interrupted run leaves either the whole file or none.

Every entry carries a content check: the SHA-256 of the bytes written, in a ``.sha256`` file
beside it (for a dataset, of each of its files), written after the entry itself. On read the
bytes are hashed again; an entry that is missing its check, does not match it (truncated,
altered) or cannot be parsed is a miss: it is removed, recomputed, and listed in
:attr:`StudyCache.invalid` so the run can report it. A damaged cache never stops a run and is
never used as is.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import shutil
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

# The one atomic writer lives in study.atomic; re-exported here for existing callers.
from study.atomic import (  # noqa: F401
    file_sha256,
    string_columns,
    write_bytes_atomic,
    write_csv_atomic,
    write_parquet_atomic,
    write_table_atomic,
    write_text_atomic,
)
from vehicle import dataset as dataset_io
from vehicle.config import to_mapping
from vehicle.dataset import META_FILE, RUNS_FILE, SAMPLES_FILE

META_KEY = b"study"
#: Modules of ``vehicle`` a simulated dataset does not depend on (file I/O, named grids: the
#: scenarios themselves are in the key).
NOT_SIMULATOR = ("dataset.py", "grids.py")


def _canonical(value: Any) -> Any:
    """JSON-able, order-stable form of parameters (tuples as lists, objects by repr)."""
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in sorted(value.items())}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


def digest(payload: Any) -> str:
    """SHA-256 (hex) of the canonical JSON of ``payload``."""
    text = json.dumps(_canonical(payload), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@lru_cache(maxsize=64)
def source_hash(module_name: str, exclude: tuple[str, ...] = ()) -> str:
    """SHA-256 of the Python sources of ``module_name``'s top-level package (or the module).

    Any edit of the package's code changes it, so cached results of changed code are redone.
    ``exclude``: files (relative to the package folder) that cannot change the results.
    """
    import importlib

    top = module_name.split(".")[0]
    mod = importlib.import_module(top)
    files: list[Path]
    if getattr(mod, "__path__", None):
        files = sorted(p for d in mod.__path__ for p in Path(d).rglob("*.py")
                       if p.relative_to(d).as_posix() not in exclude)
    else:
        target = importlib.import_module(module_name)
        files = [Path(inspect.getfile(target))]
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def dataset_key(scenarios: Sequence[Any], vehicle: Any, sensors: Any, dt: float) -> str:
    """Cache key of a simulated dataset (see the module docstring)."""
    return digest({"scenarios": [s.as_row() for s in scenarios], "vehicle": to_mapping(vehicle),
                   "sensors": to_mapping(sensors), "dt": dt,
                   "simulator": source_hash("vehicle", NOT_SIMULATOR)})


class StudyCache:
    """Paths and checked, atomic reads and writes of one cache folder.

    Attributes
    ----------
    root : Path
        The cache folder.
    invalid : list of str
        One line per entry found damaged and discarded (path and why), in this object's life.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.invalid: list[str] = []

    # --- content checks ------------------------------------------------------------------
    @staticmethod
    def _check_path(path: Path) -> Path:
        return path.with_name(path.name + ".sha256")

    def _write_check(self, files: dict[str, Path], check: Path) -> None:
        write_text_atomic(json.dumps({n: file_sha256(p) for n, p in files.items()},
                                     sort_keys=True), check)

    def _verify(self, files: dict[str, Path], check: Path) -> str | None:
        """None if every file matches its recorded hash, else why not."""
        try:
            want = json.loads(check.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            return f"content check {check.name} unreadable ({type(exc).__name__})"
        if not isinstance(want, dict) or set(want) != set(files):
            return f"content check {check.name} does not list the entry's files"
        for name, p in files.items():
            if not p.is_file():
                return f"{p.name} missing"
            if file_sha256(p) != want[name]:
                return f"{p.name} does not match its content check (truncated or altered)"
        return None

    def _discard(self, paths: list[Path], why: str) -> None:
        self.invalid.append(f"{paths[0]}: {why}; discarded and recomputed")
        for p in paths:
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)

    # --- datasets --------------------------------------------------------------------------
    def dataset_dir(self, key: str) -> Path:
        return self.root / "datasets" / key

    def _dataset_files(self, key: str) -> dict[str, Path]:
        d = self.dataset_dir(key)
        return {n: d / n for n in (RUNS_FILE, SAMPLES_FILE, META_FILE)}

    def has_dataset(self, key: str) -> bool:
        return (self.dataset_dir(key) / "samples.parquet").is_file()

    def save_dataset(self, key: str, ds: Any) -> Path:
        """Write a dataset entry (``vehicle.dataset.save_dataset``), then its content check."""
        folder = dataset_io.save_dataset(ds, self.dataset_dir(key))
        self._write_check(self._dataset_files(key), self._check_path(folder))
        return folder

    def load_dataset(self, key: str) -> Any | None:
        """The dataset of ``key``, or None (a miss) if absent or damaged (then discarded)."""
        folder = self.dataset_dir(key)
        if not folder.is_dir():
            return None
        check = self._check_path(folder)
        why = self._verify(self._dataset_files(key), check)
        if why is None:
            try:
                return dataset_io.load_dataset(folder)
            except Exception as exc:  # parse errors of any kind: a miss, never fatal
                why = f"unreadable ({type(exc).__name__}: {exc})"
        self._discard([folder, check], why)
        return None

    # --- estimates -------------------------------------------------------------------------
    def estimate_path(self, key: str) -> Path:
        return self.root / "estimates" / f"{key}.parquet"

    def has_estimate(self, key: str) -> bool:
        """Whether an entry exists (it is verified only when read, by :meth:`load_estimate`)."""
        return self.estimate_path(key).is_file()

    def save_estimate(self, key: str, frame: pd.DataFrame, meta: dict[str, Any]) -> Path:
        """Write an estimate with its metadata (JSON in the parquet schema), then its check."""
        path = self.estimate_path(key)
        # One thread: the client's cores are the workers' (a pool per small frame cost more
        # than the conversion); dictionary encoding for the string columns only.
        table = pa.Table.from_pandas(frame, preserve_index=False, nthreads=1)
        schema_meta = dict(table.schema.metadata or {})
        schema_meta[META_KEY] = json.dumps(_canonical(meta)).encode()
        write_table_atomic(table.replace_schema_metadata(schema_meta), path,
                           use_dictionary=string_columns(table))
        self._write_check({"estimate": path}, self._check_path(path))
        return path

    def load_estimate(self, key: str) -> tuple[pd.DataFrame, dict[str, Any]] | None:
        """The estimate of ``key`` and its metadata, or None (a miss) if absent or damaged.

        A damaged entry is removed and recorded in :attr:`invalid`.
        """
        path = self.estimate_path(key)
        if not path.is_file():
            return None
        check = self._check_path(path)
        why = self._verify({"estimate": path}, check)
        if why is None:
            try:
                table = pq.read_table(path)
                meta = json.loads((table.schema.metadata or {}).get(META_KEY, b"{}"))
                return table.to_pandas(), meta
            except Exception as exc:  # parse errors of any kind: a miss, never fatal
                why = f"unreadable ({type(exc).__name__}: {exc})"
        self._discard([path, check], why)
        return None
