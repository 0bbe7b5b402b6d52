"""Output folders: written only when new, empty or already ours, and by one run at a time.

``study run``, ``study run --log`` and ``study simulate`` write into a folder the user names.
Nothing a user put there may be lost, so before any long work starts :func:`check_out_dir`
refuses, with a one-line error naming the folder, a path that is a file, a folder that cannot
be written, a non-empty folder that carries none of our markers (a run manifest
:data:`MANIFEST` or a dataset's ``dataset.json``), and a folder of another kind: a study, a
campaign, a run on logs and a dataset each write their own set of files, so one kind's folder
reused by another would mix the two runs' outputs. The manifest names its kind
(:data:`KIND_KEY`); a C export (``study export --format c``) writes one too, of kind
``"c-export"``. A dataset is replaced whole, so a dataset folder holding anything besides
the dataset's files is refused too. :class:`OutDirLock` keeps two runs from writing into the
same folder at once.
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path
from typing import Literal

from vehicle.config import ConfigError
from vehicle.dataset import DATASET_FILES, META_FILE

#: The manifest a study or log run writes into its output folder (marks the folder as ours).
MANIFEST = "study_run.json"
#: The marker of a dataset folder (``vehicle.dataset.save_dataset`` writes it).
DATASET_MARKER = META_FILE
#: The lock file of a folder being written.
LOCK_FILE = ".study.lock"
#: Outputs of runs made before the manifest existed: a folder holding all of them is ours.
LEGACY_RUN_FILES = ("report.md", "metrics.csv", "metrics.parquet")
#: Entries we create ourselves, which do not make a folder "used".
OWN_ENTRIES = (LOCK_FILE, ".cache")
#: The manifest key naming the kind of run that wrote the folder.
KIND_KEY = "kind"

#: What a folder holds: one kind of run's outputs, a dataset or an estimator exported to C;
#: ``"run"`` is any of the three run kinds (for writers inside a folder whose kind was checked
#: when the run started).
Kind = Literal["study", "campaign", "logs", "run", "dataset", "c-export"]
RUN_KINDS = ("study", "campaign", "logs")
#: Kinds whose manifest names them but that are not runs.
OTHER_KINDS = ("c-export",)
_WHAT = {"study": "study output folder", "campaign": "campaign output folder",
         "logs": "log run output folder", "run": "study output folder",
         "dataset": "dataset folder", "c-export": "C export folder"}


class OutDirError(ConfigError):
    """An output folder that must not (or cannot) be written."""


def folder_kind(folder: Path) -> str | None:
    """The kind of run or dataset that wrote ``folder`` (None: no marker of ours).

    Manifests written before :data:`KIND_KEY` existed are told apart by their content: a
    campaign's names its campaign; a study's and a log run's are alike (``"study or logs"``).
    """
    folder = Path(folder)
    if (folder / MANIFEST).is_file():
        try:
            manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            manifest = {}
        if not isinstance(manifest, dict):
            manifest = {}
        kind = manifest.get(KIND_KEY)
        if kind in RUN_KINDS or kind in OTHER_KINDS:
            return kind
        return "campaign" if "campaign" in manifest else "study or logs"
    if (folder / DATASET_MARKER).is_file():
        return "dataset"
    if all((folder / f).is_file() for f in LEGACY_RUN_FILES):
        return "study or logs"
    return None


def is_ours(folder: Path, kind: Kind) -> bool:
    """Whether ``folder`` carries the marker of a ``kind`` folder this toolkit wrote."""
    found = folder_kind(folder)
    if found is None:
        return False
    if kind == "run":
        return found != "dataset" and found not in OTHER_KINDS
    return kind == found or (found == "study or logs" and kind in ("study", "logs"))


def _foreign_in_dataset(folder: Path) -> list[str]:
    """Entries of a dataset folder that are not the dataset's (a user's notes, say): the
    dataset is replaced whole, so even an entry of ours there would be lost."""
    return sorted(p.name for p in folder.iterdir() if p.name not in DATASET_FILES)


def _used(folder: Path) -> bool:
    return any(p.name not in OWN_ENTRIES for p in folder.iterdir())


def _writable(folder: Path) -> bool:
    # os.access honours permission bits; a probe file also catches read-only mounts.
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    probe = folder / f".study-probe-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError:
        return False
    return True


def check_out_dir(path: str | Path, kind: Kind = "run", option: str = "--out") -> Path:
    """Check that ``path`` may be written as a ``kind`` output folder, before any work.

    Parameters
    ----------
    path : path
        The folder.
    kind : {"study", "campaign", "logs", "run", "dataset", "c-export"}
        What will be written there (decides which marker makes a used folder ours; ``"run"``
        accepts any run kind).
    option : str
        The option or argument name used in the error messages.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutDirError
        ``path`` is a file; is a non-empty folder without our marker, or with the marker of
        another kind; is a dataset folder holding files that are not the dataset's (they
        would be lost when the dataset is replaced); or it (or, for a new folder, its nearest
        existing parent) cannot be written.
    """
    folder = Path(path)
    what = _WHAT[kind]
    if folder.exists() and not folder.is_dir():
        raise OutDirError(f"{option}: {folder} is a file; expected a folder (new, empty or a "
                          f"{what} written before), got a file")
    if folder.is_dir():
        if _used(folder) and not is_ours(folder, kind):
            found = folder_kind(folder)
            if found is not None:
                found_what = _WHAT.get(found, "study or log run output folder")
                raise OutDirError(f"{option}: {folder} is a {found_what}, not a {what}; "
                                  "refusing to mix two kinds of outputs in one folder: "
                                  "choose a new or empty folder")
            marker = DATASET_MARKER if kind == "dataset" else MANIFEST
            raise OutDirError(f"{option}: {folder} is not empty and is not a {what} (no "
                              f"{marker}); refusing to write into it: choose a new or empty "
                              "folder")
        foreign = _foreign_in_dataset(folder) if kind == "dataset" else []
        if foreign:
            raise OutDirError(f"{option}: {folder} is a dataset folder that also holds "
                              f"{', '.join(foreign)} (not the dataset's files); refusing to "
                              "replace it, as they would be lost: move them out or choose "
                              "another folder")
        if not _writable(folder):
            raise OutDirError(f"{option}: {folder} is not writable")
        return folder
    parent = folder.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise OutDirError(f"{option}: {folder} cannot be created: {parent} is a file")
    if not _writable(parent):
        raise OutDirError(f"{option}: {folder} cannot be created: {parent} is not writable")
    return folder


def check_out_file(path: str | Path, *, force: bool = False, option: str = "--out") -> Path:
    """Check, before any work, that ``path`` may be written as an output file.

    The single-file outputs (an exported network, an identified vehicle file) follow the rule
    of the folders: a new file is written; an existing one only when the user says so
    (``force``), never silently.

    Parameters
    ----------
    path : path
        The file.
    force : bool
        Whether an existing file may be replaced.
    option : str
        The option named in the errors.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutDirError
        ``path`` is a folder; exists and ``force`` is false; or its folder cannot be created
        or written.
    """
    target = Path(path)
    if target.is_dir():
        raise OutDirError(f"{option}: {target} is a folder; expected the path of a file to "
                          "write")
    if target.exists() and not force:
        raise OutDirError(f"{option}: {target} exists; refusing to overwrite it (give --force "
                          "to replace it, or choose another name)")
    parent = target.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise OutDirError(f"{option}: {target} cannot be created: {parent} is a file")
    if not _writable(parent):
        raise OutDirError(f"{option}: {target} cannot be created: {parent} is not writable")
    return target


def check_cache_dir(path: str | Path, option: str = "--cache") -> Path:
    """Check, before any work, that ``path`` can be the cache folder (made if missing).

    The cache holds only entries of ours under content keys, so any folder that can be
    written will do; a file or a folder that cannot be written is refused with one line
    instead of failing after the simulation.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutDirError
        ``path`` is a file, or it (or, for a new folder, its nearest existing parent) cannot
        be written.
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise OutDirError(f"{option}: {folder} is a file; expected a cache folder (new or "
                          "written before), got a file")
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise OutDirError(f"{option}: {folder} cannot be created: {probe} is a file")
    if not _writable(probe):
        raise OutDirError(f"{option}: {folder} is not writable" if probe == folder else
                          f"{option}: {folder} cannot be created: {probe} is not writable")
    return folder


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


class OutDirLock:
    """Exclusive use of an output folder by one run (a lock file made with ``O_EXCL``).

    A lock left by a process that no longer runs on this host is taken over; one held by a
    live process (or on another host) is refused with the holder named.

    Parameters
    ----------
    folder : path
        The output folder (created if missing).
    option : str
        The option name used in the error message.
    kind : {"study", "campaign", "logs", "run", "dataset", "c-export"}
        What the folder holds (see :func:`check_out_dir`).
    """

    def __init__(self, folder: str | Path, option: str = "--out", kind: Kind = "run") -> None:
        self.folder = Path(folder)
        self.option = option
        self.kind = kind
        self.path = self.folder / LOCK_FILE
        self._held = False
        self._created = False

    def acquire(self) -> OutDirLock:
        """Take the lock; raise :class:`OutDirError` if another run holds it.

        The folder is checked first (:func:`check_out_dir`): a file or a user's folder is
        refused before the lock would create anything.
        """
        check_out_dir(self.folder, self.kind, self.option)
        self._created = not self.folder.exists()
        self.folder.mkdir(parents=True, exist_ok=True)
        me = {"pid": os.getpid(), "host": socket.gethostname()}
        for _ in range(2):  # the second try after removing a stale lock
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    holder = json.loads(self.path.read_text())
                    pid, host = int(holder["pid"]), str(holder["host"])
                except (OSError, ValueError, KeyError, TypeError):
                    pid, host = -1, "?"
                if host == me["host"] and pid > 0 and not _alive(pid):
                    self.path.unlink(missing_ok=True)  # stale: its process is gone
                    continue
                raise OutDirError(f"{self.option}: {self.folder} is in use by another run "
                                  f"(process {pid} on {host}, lock {self.path}); wait for it "
                                  "or choose another folder") from None
            with os.fdopen(fd, "w") as fh:
                json.dump(me, fh)
            self._held = True
            return self
        raise OutDirError(f"{self.option}: {self.folder}: cannot take the lock {self.path}")

    def release(self) -> None:
        """Give the lock back (only if this object holds it)."""
        if self._held:
            self.path.unlink(missing_ok=True)
            self._held = False
            if self._created:  # a run refused before writing leaves no empty folder behind
                try:
                    self.folder.rmdir()
                except OSError:  # not empty: the run wrote its outputs
                    pass

    def __enter__(self) -> OutDirLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
