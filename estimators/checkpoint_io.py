"""Checkpoint files of the learned estimators: one atomic writer and one file hash.

A checkpoint is a pair, ``NAME.safetensors`` (weights) and ``NAME.json`` (metadata that
records the weights' SHA-256). Both files are written beside their targets and renamed into
place, weights first, so an interrupted write leaves the previous pair or a complete new
weights file whose hash the old JSON does not match (refused on load), never a partial file.
Files get ordinary permissions (``0666 & ~umask``), not ``mkstemp``'s 0600.

(:mod:`study.atomic` is the study's writer; ``estimators`` may not import ``study``.)
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes, hex (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def metadata_digest(meta: dict[str, Any], keys: tuple[str, ...], domain: bytes) -> str:
    """SHA-256 of the fields ``keys`` of checkpoint metadata, in a checkpoint kind's ``domain``.

    Canonical JSON (sorted keys, no whitespace); a missing field counts as ``null``. Floats are
    written as Python's shortest round-trip repr, so re-formatting a number without changing
    its value keeps the digest.

    Raises
    ------
    ValueError
        A covered field holds NaN or infinity (not JSON).
    """
    covered = {k: meta.get(k) for k in keys}
    blob = json.dumps(covered, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(domain + blob.encode("utf-8")).hexdigest()


def check_sealed(meta: dict[str, Any], meta_path: Path, keys: tuple[str, ...], domain: bytes,
                 version: int, upgrade: str, error: type[Exception]) -> None:
    """Refuse checkpoint metadata that is unsealed, of another version or edited after writing.

    Parameters
    ----------
    meta : dict
        The metadata as read.
    meta_path : Path
        Its file (named in the messages).
    keys, domain : tuple of str, bytes
        The covered fields and the kind's digest domain (:func:`metadata_digest`).
    version : int
        The format version this toolkit reads (version 1 had no integrity hash).
    upgrade : str
        The function that seals a trusted version-1 file (named in the message).
    error : type
        The exception raised, with a message naming the file and the reason.
    """
    found = meta.get("format_version")
    if found == 1:
        raise error(f"{meta_path}: checkpoint format version 1 has no integrity hash over its "
                    f"metadata; this toolkit reads {version}. If you trust the file, upgrade "
                    f"it with {upgrade}(path)")
    if found != version:
        raise error(f"{meta_path}: checkpoint format version {found!r}, this toolkit reads "
                    f"{version}")
    try:
        digest = metadata_digest(meta, keys, domain)
    except (TypeError, ValueError) as exc:  # e.g. NaN written into the normalization
        raise error(f"{meta_path}: invalid metadata ({exc})") from None
    if digest != meta.get("integrity_sha256"):
        raise error(
            f"{meta_path}: integrity SHA-256 {digest[:12]}... differs from the recorded "
            f"{str(meta.get('integrity_sha256'))[:12]}...: a field that determines the output "
            f"({', '.join(k for k in keys if k != 'format')}) was edited after the checkpoint "
            "was written")


def _temp_beside(path: Path) -> str:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    umask = os.umask(0)  # read by setting it: set and restore at once
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return tmp


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file beside it, then a rename): an
    interruption leaves the old file or the new one, never a part. The estimators' one writer
    (``estimators`` may not import ``study.atomic``)."""
    path = Path(path)
    tmp = _temp_beside(path)
    try:
        Path(tmp).write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_json(path: str | os.PathLike, meta: dict[str, Any], indent: int) -> None:
    """Write ``meta`` as JSON to ``path`` atomically (:func:`write_text`)."""
    write_text(path, json.dumps(meta, indent=indent) + "\n")


def save_pair(weights_path: Path, meta_path: Path, arrays: dict[str, np.ndarray], fmt: str,
              make_meta: Callable[[str], dict[str, Any]], indent: int) -> Path:
    """Write a safetensors weights file and its JSON metadata atomically.

    Parameters
    ----------
    weights_path, meta_path : Path
        Targets; their folder is created if needed.
    arrays : dict
        Tensors to store (as given; cast before).
    fmt : str
        Format marker stored in the safetensors header.
    make_meta : callable
        Given the weights file's SHA-256 (hex), returns the metadata to write.
    indent : int
        JSON indentation.

    Returns
    -------
    Path
        The weights file.
    """
    from safetensors.numpy import save_file

    weights_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_beside(weights_path)
    try:
        save_file(arrays, tmp, metadata={"format": fmt})
        meta = make_meta(file_sha256(tmp))
        os.replace(tmp, weights_path)
        write_json(meta_path, meta, indent)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return weights_path
