"""The project's one atomic file writer: write beside the target, then rename into place.

Every output and cache file of ``study`` goes through :func:`write_atomic`, so an interrupted
run leaves either the whole file or none, and every file gets the same permissions (ordinary
``0666 & ~umask``, i.e. 0644 under the usual umask, not ``mkstemp``'s 0600).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq


def _umask() -> int:
    # os.umask can only be read by setting it: set and restore at once.
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``.

    Parameters
    ----------
    path : path
        The target file; its folder is created if needed.
    write : callable
        Writes the complete content to the temporary path it is given.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs are ordinary files
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(text: str, path: str | Path) -> Path:
    """Write a text file (UTF-8) atomically."""
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_bytes_atomic(data: bytes, path: str | Path) -> Path:
    """Write a binary file atomically."""
    return write_atomic(path, lambda tmp: tmp.write_bytes(data))


def write_table_atomic(table: pa.Table, path: str | Path, **options) -> Path:
    """Write a pyarrow table as Parquet atomically (``options``: of ``pq.write_table``)."""
    return write_atomic(path, lambda tmp: pq.write_table(table, tmp, **options))


def string_columns(table: pa.Table) -> list[str]:
    """The table's string columns: the ones worth dictionary encoding in Parquet.

    Float columns of estimates and samples hardly repeat: pyarrow's default dictionary
    encoding of every column made those writes about 4 times slower and the files larger.
    """
    return [f.name for f in table.schema
            if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)
            or pa.types.is_dictionary(f.type)]


def write_parquet_atomic(frame: pd.DataFrame, path: str | Path) -> Path:
    """Write a DataFrame as Parquet (no index) atomically, dictionary-encoding only text."""
    table = pa.Table.from_pandas(frame, preserve_index=False)
    return write_table_atomic(table, path, use_dictionary=string_columns(table))


def write_csv_atomic(frame: pd.DataFrame, path: str | Path) -> Path:
    """Write a DataFrame as CSV (no index) atomically."""
    return write_atomic(path, lambda tmp: frame.to_csv(tmp, index=False))


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
