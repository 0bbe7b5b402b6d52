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
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import tempfile
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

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
    from vehicle.config import to_mapping

    return digest({"scenarios": [s.as_row() for s in scenarios], "vehicle": to_mapping(vehicle),
                   "sensors": to_mapping(sensors), "dt": dt,
                   "simulator": source_hash("vehicle", NOT_SIMULATOR)})


class StudyCache:
    """Paths and atomic reads/writes of one cache folder."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def dataset_dir(self, key: str) -> Path:
        return self.root / "datasets" / key

    def has_dataset(self, key: str) -> bool:
        return (self.dataset_dir(key) / "samples.parquet").is_file()

    def estimate_path(self, key: str) -> Path:
        return self.root / "estimates" / f"{key}.parquet"

    def has_estimate(self, key: str) -> bool:
        return self.estimate_path(key).is_file()

    def save_estimate(self, key: str, frame: pd.DataFrame, meta: dict[str, Any]) -> Path:
        """Write an estimate with its metadata (JSON in the parquet schema), atomically."""
        path = self.estimate_path(key)
        table = pa.Table.from_pandas(frame, preserve_index=False)
        schema_meta = dict(table.schema.metadata or {})
        schema_meta[META_KEY] = json.dumps(_canonical(meta)).encode()
        write_table_atomic(table.replace_schema_metadata(schema_meta), path)
        return path

    def load_estimate(self, key: str) -> tuple[pd.DataFrame, dict[str, Any]]:
        table = pq.read_table(self.estimate_path(key))
        meta = json.loads((table.schema.metadata or {}).get(META_KEY, b"{}"))
        return table.to_pandas(), meta


def _atomic(path: Path, write) -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs are ordinary files
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_table_atomic(table: pa.Table, path: Path) -> Path:
    """Write a parquet file atomically."""
    return _atomic(Path(path), lambda tmp: pq.write_table(table, tmp))


def write_parquet_atomic(frame: pd.DataFrame, path: str | Path) -> Path:
    """Write a DataFrame as parquet atomically (no index)."""
    return _atomic(Path(path), lambda tmp: frame.to_parquet(tmp, index=False))


def write_csv_atomic(frame: pd.DataFrame, path: str | Path) -> Path:
    """Write a DataFrame as CSV atomically (no index)."""
    return _atomic(Path(path), lambda tmp: frame.to_csv(tmp, index=False))


def write_text_atomic(text: str, path: str | Path) -> Path:
    """Write a text file atomically (UTF-8)."""
    return _atomic(Path(path), lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_bytes_atomic(data: bytes, path: str | Path) -> Path:
    """Write a binary file atomically."""
    return _atomic(Path(path), lambda tmp: tmp.write_bytes(data))
