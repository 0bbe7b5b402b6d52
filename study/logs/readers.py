"""Log readers: CSV, Parquet, MATLAB ``.mat``, ASAM MDF4 and ROS bags, chosen from the file or
the map.

A reader returns a :class:`RawLog`: named signals as float arrays in the log's own units, each
with its own time stamps where the format has them (MDF, ROS bags) or ``None`` where the
table's time column applies (CSV, Parquet, MAT). The format is told from the file's first bytes
(a ROS 2 bag folder: its ``metadata.yaml``) and checked against its extension; a mismatch (a
``.csv`` that is Parquet) or an empty file is a :class:`~study.logs.errors.LogError` naming the
file, never a silent guess. A bag's signals are the topic fields the map asks for
(:mod:`study.logs.rosbag`), named ``topic:field``.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from study.logs.errors import LogError
from study.logs.rosbag import BagField

FORMATS: tuple[str, ...] = ("csv", "parquet", "mat", "mdf", "rosbag")
EXTENSIONS: dict[str, str] = {
    ".csv": "csv", ".tsv": "csv", ".txt": "csv",
    ".parquet": "parquet", ".pq": "parquet",
    ".mat": "mat",
    ".mf4": "mdf", ".mdf": "mdf",
    ".bag": "rosbag", ".mcap": "rosbag", ".db3": "rosbag",
}
#: Formats whose channels are topic fields (``topic`` and ``field`` in the map), not columns.
BAG_FORMATS: frozenset[str] = frozenset({"rosbag"})
_SNIFF_BYTES = 8192


@dataclass(frozen=True)
class Signal:
    """One column of a log, in the log's own unit.

    Parameters
    ----------
    values : ndarray
        Samples; float64, or object where the column is not numeric (reported on use).
    t : ndarray or None
        The signal's own time stamps [s] (MDF, ROS bags), or ``None``: the map's time column
        applies.
    """

    values: np.ndarray
    t: np.ndarray | None = None


@dataclass(frozen=True)
class RawLog:
    """A log as read: the file, its format and its signals by column name.

    ``duplicates`` names the columns the file has more than once, with their positions
    (1-based); only the first is in ``signals``, and the importer refuses a mapped one (which
    is meant cannot be told). ``notes`` are what the reader tells the import warnings (a bag:
    which time stamps each topic has).
    """

    path: Path
    format: str
    signals: Mapping[str, Signal]
    duplicates: Mapping[str, tuple[int, ...]] = field(default_factory=dict)
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class ReaderOptions:
    """Reader settings from the channel map's ``[reader]`` table.

    Parameters
    ----------
    format : str or None
        Force a reader (one of :data:`FORMATS`); ``None`` tells it from the file.
    delimiter : str or None
        CSV field separator; ``None`` sniffs ``,``, ``;``, tab from the header line.
    decimal : str
        CSV decimal mark.
    skip_rows : int
        CSV rows right under the header to skip (exports often put units there).
    """

    format: str | None = None
    delimiter: str | None = None
    decimal: str = "."
    skip_rows: int = 0


def sniff(path: Path) -> str | None:
    """The format the file's first bytes show, or ``None`` if they show none of ours.

    Raises
    ------
    LogError
        The file does not exist or is empty; a folder that is not a ROS 2 bag.
    """
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "rosbag"
        raise LogError(f"{path}: a folder without metadata.yaml (not a ROS 2 bag); give a log "
                       "file or a ROS 2 bag folder")
    try:
        with open(path, "rb") as fh:
            head = fh.read(_SNIFF_BYTES)
    except FileNotFoundError:
        raise LogError(f"{path}: file not found") from None
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({exc.strerror})") from None
    if not head:
        raise LogError(f"{path}: empty file")
    if head.startswith(b"PAR1"):
        return "parquet"
    if head.startswith((b"MDF     ", b"UnFinMF ")):
        return "mdf"
    if head.startswith(b"MATLAB"):
        return "mat"
    if head.startswith((b"\x89MCAP", b"#ROSBAG V2.0", b"SQLite format 3\x00")):
        return "rosbag"
    if b"\x00" not in head:
        return "csv"
    return None


def choose_format(path: Path, forced: str | None = None) -> str:
    """The reader for ``path``: the map's choice, else the extension, checked against content.

    Raises
    ------
    LogError
        Empty file; content contradicting the extension or the map's reader; a format that
        cannot be told.
    """
    content = sniff(path)
    if forced is not None:
        if forced not in FORMATS:
            raise LogError(f"{path}: unknown reader {forced!r}; known readers: "
                           f"{', '.join(FORMATS)}")
        # MATLAB v4 files have no signature: only a recognised other format contradicts "mat".
        if content is not None and content != forced:
            raise LogError(f"{path}: the map names reader {forced!r} but the file's content "
                           f"is {content}")
        return forced
    by_ext = "rosbag" if path.is_dir() else EXTENSIONS.get(path.suffix.lower())
    if by_ext is None:
        if content is None:
            raise LogError(f"{path}: cannot tell the format from the extension "
                           f"{path.suffix!r} or the content; name one of {', '.join(FORMATS)} "
                           "as [reader].format in the map")
        return content
    if content is not None and content != by_ext:
        raise LogError(f"{path}: the extension says {by_ext} but the content is {content}")
    if content is None and by_ext != "mat":
        raise LogError(f"{path}: not a {by_ext} file (binary content not recognised)")
    return by_ext


def read_log(path: str | Path, options: ReaderOptions = ReaderOptions(),
             fields: Sequence[BagField] = ()) -> RawLog:
    """Read a log file with the reader its content (or the map) calls for.

    Parameters
    ----------
    path : str or Path
        The log file (a ROS 2 bag: its folder or its ``.mcap``/``.db3`` file).
    options : ReaderOptions
        The map's ``[reader]`` table.
    fields : sequence of BagField
        The topic fields to read from a ROS bag (the map's ``topic``/``field`` entries); a
        file with columns (every other format) takes none.

    Raises
    ------
    LogError
        Unreadable, empty, of another format than declared, or without data rows; topic
        fields asked of a file with columns, or none of a bag; an unknown topic or field.
    """
    path = Path(path)
    fmt = choose_format(path, options.format)
    notes: tuple[str, ...] = ()
    if fmt in BAG_FORMATS:
        from study.logs.rosbag import read_bag

        read, notes = read_bag(path, fields)
        signals = {name: Signal(values, t) for name, (values, t) in read.items()}
    elif fields:
        f = fields[0]
        what = f" for {f.key}" if f.key else ""
        raise LogError(f"{path}: the map names ROS topics (topic {f.topic!r}, field "
                       f"{f.field!r}{what}), but this is a {fmt} file, with columns: name its "
                       "columns in the map (column = ...), or give a ROS bag")
    else:
        reader = {"csv": _read_csv, "parquet": _read_parquet, "mat": _read_mat,
                  "mdf": _read_mdf}[fmt]
        signals = reader(path, options)
    if not signals:
        raise LogError(f"{path}: no signals found ({fmt})")
    if all(len(s.values) == 0 for s in signals.values()):
        raise LogError(f"{path}: no data rows ({fmt})")
    duplicates = _duplicates(_csv_header(path, options)[1]) if fmt == "csv" else {}
    return RawLog(path=path, format=fmt, signals=signals, duplicates=duplicates, notes=notes)


def _numeric(values: np.ndarray) -> np.ndarray:
    """Float64 where the column is numeric, else left as is (the importer names the column)."""
    try:
        return np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return np.asarray(values, dtype=object)


def _from_frame(frame: pd.DataFrame) -> dict[str, Signal]:
    return {str(c): Signal(_numeric(frame[c].to_numpy())) for c in frame.columns}


def _csv_header(path: Path, opt: ReaderOptions) -> tuple[str, list[str]]:
    """The CSV file's separator (the map's, else sniffed from the header) and column names."""
    with open(path, encoding="utf-8", errors="replace", newline="") as fh:
        header = fh.readline()
    sep = opt.delimiter
    if sep is None:
        try:
            sep = csv.Sniffer().sniff(header, delimiters=",;\t").delimiter
        except csv.Error:
            sep = ","  # one column: any separator reads it
    return sep, [c.strip() for c in next(csv.reader([header], delimiter=sep), [])]


def _duplicates(names: list[str]) -> dict[str, tuple[int, ...]]:
    """Column names given more than once, with their 1-based positions."""
    positions: dict[str, list[int]] = {}
    for i, name in enumerate(names, start=1):
        positions.setdefault(name, []).append(i)
    return {n: tuple(p) for n, p in positions.items() if len(p) > 1}


def _read_csv(path: Path, opt: ReaderOptions) -> dict[str, Signal]:
    sep, names = _csv_header(path, opt)
    try:
        frame = pd.read_csv(path, sep=sep, decimal=opt.decimal,
                            skiprows=range(1, 1 + opt.skip_rows), encoding_errors="replace")
    except pd.errors.EmptyDataError:
        raise LogError(f"{path}: empty file (no header)") from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise LogError(f"{path}: not a readable CSV file ({exc})") from None
    if len(names) == len(frame.columns):
        # pandas renames a repeated name ("ay.1", which may be a real column too): keep the
        # file's names and the first column of each (RawLog.duplicates names the repeats).
        frame.columns = names
        frame = frame.loc[:, ~frame.columns.duplicated()]
    else:
        frame.columns = [str(c).strip() for c in frame.columns]
    return _from_frame(frame)


def _read_parquet(path: Path, opt: ReaderOptions) -> dict[str, Signal]:
    try:
        frame = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise LogError(f"{path}: not a readable Parquet file ({exc})") from None
    return _from_frame(frame)


def _flatten(prefix: str, value: object, out: dict[str, Signal]) -> None:
    """MAT variables and struct fields as ``a.b.c`` columns (CarMaker's ``Car.vx`` is a struct)."""
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else k, v, out)
        return
    arr = np.asarray(value)
    if arr.dtype.kind in "biuf" and arr.ndim == 1:
        out[prefix] = Signal(arr.astype(float))
    # Matrices, strings and cells are not signals: left out, so a map naming one gets
    # "column missing" with the list of what the file has.


def _read_mat(path: Path, opt: ReaderOptions) -> dict[str, Signal]:
    import scipy.io

    with open(path, "rb") as fh:
        if b"MATLAB 7.3" in fh.read(128):
            raise LogError(f"{path}: MATLAB v7.3 (HDF5) files are not supported; save with "
                           "save(..., '-v7')")
    try:
        data = scipy.io.loadmat(path, squeeze_me=True, simplify_cells=True)
    except Exception as exc:  # scipy raises ValueError, TypeError, MatReadError...
        raise LogError(f"{path}: not a readable MATLAB file ({exc})") from None
    out: dict[str, Signal] = {}
    for name, value in data.items():
        if not name.startswith("__"):
            _flatten(name, value, out)
    return out


def _read_mdf(path: Path, opt: ReaderOptions) -> dict[str, Signal]:
    from asammdf import MDF

    out: dict[str, Signal] = {}
    try:
        with MDF(path) as mdf:
            for sig in mdf.iter_channels(skip_master=True):
                if sig.name in out:  # same name in two groups: the first one wins
                    continue
                out[sig.name] = Signal(_numeric(np.asarray(sig.samples)),
                                       np.asarray(sig.timestamps, dtype=float))
    except LogError:
        raise
    except Exception as exc:  # asammdf raises many types for a damaged file
        raise LogError(f"{path}: not a readable MDF file ({exc})") from None
    return out
