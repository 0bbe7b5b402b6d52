"""Output folders: written only when new, empty or already ours, and by one run at a time.

``study run``, ``study run --log`` and ``study simulate`` write into a folder the user names.
Nothing a user put there may be lost, so before any long work starts :func:`check_out_dir`
refuses, with a one-line error naming the folder, a path that is a file, a folder that cannot
be written, and a non-empty folder that carries none of our markers (a run manifest
:data:`MANIFEST` or a dataset's ``dataset.json``). :class:`OutDirLock` keeps two runs from
writing into the same folder at once.
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path
from typing import Literal

from vehicle.config import ConfigError

#: The manifest a study or log run writes into its output folder (marks the folder as ours).
MANIFEST = "study_run.json"
#: The marker of a dataset folder (``vehicle.dataset.save_dataset`` writes it).
DATASET_MARKER = "dataset.json"
#: The lock file of a folder being written.
LOCK_FILE = ".study.lock"
#: Outputs of runs made before the manifest existed: a folder holding all of them is ours.
LEGACY_RUN_FILES = ("report.md", "metrics.csv", "metrics.parquet")
#: Entries we create ourselves, which do not make a folder "used".
OWN_ENTRIES = (LOCK_FILE, ".cache")

Kind = Literal["run", "dataset"]


class OutDirError(ConfigError):
    """An output folder that must not (or cannot) be written."""


def is_ours(folder: Path, kind: Kind) -> bool:
    """Whether ``folder`` carries the marker of a ``kind`` folder this toolkit wrote."""
    if kind == "dataset":
        return (folder / DATASET_MARKER).is_file()
    return (folder / MANIFEST).is_file() or all((folder / f).is_file()
                                                 for f in LEGACY_RUN_FILES)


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
    kind : {"run", "dataset"}
        What will be written there (decides which marker makes a used folder ours).
    option : str
        The option or argument name used in the error messages.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutDirError
        ``path`` is a file; is a non-empty folder without our marker; or it (or, for a new
        folder, its nearest existing parent) cannot be written.
    """
    folder = Path(path)
    what = "study output folder" if kind == "run" else "dataset folder"
    if folder.exists() and not folder.is_dir():
        raise OutDirError(f"{option}: {folder} is a file; expected a folder (new, empty or a "
                          f"{what} written before), got a file")
    if folder.is_dir():
        if _used(folder) and not is_ours(folder, kind):
            marker = MANIFEST if kind == "run" else DATASET_MARKER
            raise OutDirError(f"{option}: {folder} is not empty and is not a {what} (no "
                              f"{marker}); refusing to write into it: choose a new or empty "
                              "folder")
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
    kind : {"run", "dataset"}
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
