"""LSTM checkpoints: safetensors weights + a JSON metadata file; loading never executes code.

A checkpoint ``NAME`` is two files side by side:

- ``NAME.safetensors``: the canonical float32 weights (:data:`WEIGHT_NAMES`); safetensors is a
  flat header + raw tensor bytes, so reading it cannot run code (unlike a pickle / ``torch.save``);
- ``NAME.json``: format marker, architecture, channels, normalization, training configuration,
  dataset hash, package version, split, epochs, losses, the SHA-256 of the weights file and
  ``integrity_sha256``.

``integrity_sha256`` covers everything that affects the network's output: the metadata fields
of :data:`COVERED_KEYS` (input channels and their order, normalization, window length, sizes,
architecture) and, through ``weights_sha256``, the weights. Training provenance (history,
losses, command, dataset, split, timings and any ``training_data_*`` identity key) is not
covered, so it may be annotated after training; every field the inference reads must be in
:data:`COVERED_KEYS`.

:func:`read_metadata` checks that the metadata is JSON of this format and version and that
``integrity_sha256`` matches its covered fields (an edited normalization or channel list stops
here). :func:`load_checkpoint` then checks, before parsing any tensor, that the weights file's
SHA-256 equals the recorded one (a corrupted, truncated, swapped or foreign file stops here), and
that every weight has the recorded shape and is finite. Any failure raises
:class:`CheckpointError` with the reason, naming the file. Files that are pickles (``.pt``,
``.pth``, ``.pkl``, ``.ckpt``) are refused by name and never opened.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from estimators.checkpoint_io import (
    check_sealed,
    file_sha256,
    metadata_digest,
    save_pair,
    write_json,
)
from estimators.lstm.config import resolve_channels
from estimators.lstm.network_names import WEIGHT_NAMES, count, weight_shapes
from estimators.lstm.windows import Normalization

FORMAT = "lateral-velocity-toolkit/lstm-checkpoint"
#: Version 2 added ``integrity_sha256``; version 1 files are refused (see
#: :func:`upgrade_checkpoint`).
FORMAT_VERSION = 2
#: Metadata fields that determine the output, covered by ``integrity_sha256``.
COVERED_KEYS = ("format", "format_version", "architecture", "channels", "seq_len",
                "hidden_size", "dense_size", "target", "normalization", "parameter_count",
                "weights_sha256")
_INTEGRITY_DOMAIN = b"lateral-velocity-toolkit/lstm-checkpoint-integrity/v2\n"
WEIGHTS_SUFFIX = ".safetensors"
META_SUFFIX = ".json"
#: Names of the checkpoints shipped as package data (``estimators/lstm/data``).
SHIPPED = ("lstm", "lstm5")
_PICKLE_SUFFIXES = (".pt", ".pth", ".pkl", ".pickle", ".ckpt", ".bin")
_MAX_META_BYTES = 16 * 1024 * 1024


class CheckpointError(ValueError):
    """A file is not a valid LSTM checkpoint of this toolkit (the message says why)."""


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint.

    Attributes
    ----------
    weights : dict of str -> ndarray
        Canonical float32 weights.
    metadata : dict
        The JSON metadata, as written.
    path : Path
        The weights file.
    """

    weights: dict[str, np.ndarray]
    metadata: dict[str, Any]
    path: Path

    @property
    def channels(self) -> tuple[str, ...]:
        """Input channels, in network input order."""
        return tuple(self.metadata["channels"])

    @property
    def seq_len(self) -> int:
        """Window length [samples]."""
        return int(self.metadata["seq_len"])

    @property
    def hidden_size(self) -> int:
        """LSTM units."""
        return int(self.metadata["hidden_size"])

    @property
    def normalization(self) -> Normalization:
        """Input normalization fitted on the training split."""
        return Normalization.from_json(self.metadata["normalization"], self.channels)


def data_dir() -> Path:
    """Folder of the shipped checkpoints (package data)."""
    return Path(str(resources.files("estimators.lstm") / "data"))


def checkpoint_paths(ref: str | os.PathLike) -> tuple[Path, Path]:
    """(weights, metadata) paths of a checkpoint given by shipped name, stem or either file.

    Raises
    ------
    CheckpointError
        For a pickle-style file name (refused without opening it).
    """
    if isinstance(ref, str) and ref in SHIPPED:
        stem = data_dir() / ref
    else:
        p = Path(ref)
        if p.suffix.lower() in _PICKLE_SUFFIXES:
            raise CheckpointError(
                f"{p}: pickle-based checkpoints ({p.suffix}) are refused because loading them "
                f"can execute code; expected NAME{WEIGHTS_SUFFIX} + NAME{META_SUFFIX}"
            )
        stem = p.with_suffix("") if p.suffix in (WEIGHTS_SUFFIX, META_SUFFIX) else p
    return stem.with_name(stem.name + WEIGHTS_SUFFIX), stem.with_name(stem.name + META_SUFFIX)


def integrity_digest(meta: dict[str, Any]) -> str:
    """SHA-256 of the output-determining fields :data:`COVERED_KEYS` of checkpoint metadata
    (:func:`estimators.checkpoint_io.metadata_digest`)."""
    return metadata_digest(meta, COVERED_KEYS, _INTEGRITY_DOMAIN)


def _read_json(meta_path: Path) -> Any:
    if not meta_path.is_file():
        raise CheckpointError(f"{meta_path}: checkpoint metadata file not found")
    if meta_path.stat().st_size > _MAX_META_BYTES:
        raise CheckpointError(f"{meta_path}: too large for checkpoint metadata")
    try:
        return json.loads(meta_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{meta_path}: not JSON ({exc}); corrupted or foreign file") from None


def read_metadata(ref: str | os.PathLike) -> dict[str, Any]:
    """The validated JSON metadata of a checkpoint (weights not read).

    Raises
    ------
    CheckpointError
        Missing file, not JSON, not this format or version, inconsistent fields, or covered
        fields edited after writing (``integrity_sha256`` differs).
    """
    _, meta_path = checkpoint_paths(ref)
    meta = _read_json(meta_path)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{meta_path}: not an LSTM checkpoint of this toolkit "
                              f"(format marker {FORMAT!r} missing)")
    check_sealed(meta, meta_path, COVERED_KEYS, _INTEGRITY_DOMAIN, FORMAT_VERSION,
                 "estimators.lstm.checkpoint.upgrade_checkpoint", CheckpointError)
    try:
        channels = resolve_channels(tuple(meta["channels"]))
        sizes = (len(channels), int(meta["hidden_size"]), int(meta["dense_size"]))
        if int(meta["seq_len"]) < 1:
            raise ValueError("seq_len < 1")
        Normalization.from_json(meta["normalization"], channels)
        str(meta["weights_sha256"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{meta_path}: invalid metadata ({exc})") from None
    meta["_shapes"] = weight_shapes(*sizes)
    return meta


def load_checkpoint(ref: str | os.PathLike) -> Checkpoint:
    """Load and verify a checkpoint (shipped name, stem, or either of its files).

    Raises
    ------
    CheckpointError
        See the module notes; the message names the file and the reason.
    """
    weights_path, meta_path = checkpoint_paths(ref)
    meta = read_metadata(ref)
    shapes = meta.pop("_shapes")
    if not weights_path.is_file():
        raise CheckpointError(f"{weights_path}: checkpoint weights file not found")
    digest = file_sha256(weights_path)
    if digest != meta["weights_sha256"]:
        raise CheckpointError(
            f"{weights_path}: SHA-256 {digest[:12]}... differs from the "
            f"{meta['weights_sha256'][:12]}... recorded in {meta_path.name}: the weights are "
            "corrupted, altered or not the ones this metadata describes"
        )
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    try:
        weights = load_file(str(weights_path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{weights_path}: not a readable safetensors file ({exc})") from None
    if set(weights) != set(WEIGHT_NAMES):
        raise CheckpointError(f"{weights_path}: tensors {sorted(weights)}, expected "
                              f"{sorted(WEIGHT_NAMES)}")
    for name, shape in shapes.items():
        w = weights[name]
        if tuple(w.shape) != tuple(shape) or w.dtype != np.float32:
            raise CheckpointError(f"{weights_path}: {name} is {w.dtype}{tuple(w.shape)}, "
                                  f"expected float32{tuple(shape)}")
        if not np.all(np.isfinite(w)):
            raise CheckpointError(f"{weights_path}: {name} holds non-finite values")
    return Checkpoint(weights={k: weights[k] for k in WEIGHT_NAMES}, metadata=meta,
                      path=weights_path)


def save_checkpoint(path: str | os.PathLike, weights: dict[str, np.ndarray],
                    metadata: dict[str, Any]) -> Path:
    """Write ``NAME.safetensors`` and ``NAME.json`` atomically (each via a rename).

    Parameters
    ----------
    path : path-like
        Stem or either file name.
    weights : dict
        Canonical weights (cast to float32).
    metadata : dict
        JSON-ready metadata; must hold ``channels``, ``seq_len``, ``hidden_size``,
        ``dense_size`` and ``normalization``. Format marker, version, parameter count, the
        weights' SHA-256 and the integrity SHA-256 (:func:`integrity_digest`) are added here.

    Returns
    -------
    Path
        The weights file.
    """
    weights_path, meta_path = checkpoint_paths(path)
    arrays = {k: np.ascontiguousarray(weights[k], dtype=np.float32) for k in WEIGHT_NAMES}
    shapes = weight_shapes(len(metadata["channels"]), int(metadata["hidden_size"]),
                           int(metadata["dense_size"]))
    for k, shape in shapes.items():
        if arrays[k].shape != shape:
            raise ValueError(f"{k}: shape {arrays[k].shape}, expected {shape}")
    def make_meta(weights_sha256: str) -> dict[str, Any]:
        meta = {"format": FORMAT, "format_version": FORMAT_VERSION, **metadata,
                "parameter_count": count(shapes), "weights_file": weights_path.name,
                "weights_sha256": weights_sha256}
        meta.pop("integrity_sha256", None)
        meta["integrity_sha256"] = integrity_digest(meta)
        return meta

    save_pair(weights_path, meta_path, arrays, FORMAT, make_meta, indent=2)
    return weights_path


def upgrade_checkpoint(ref: str | os.PathLike) -> Path:
    """Rewrite a format-1 checkpoint's JSON as format 2 (adds ``integrity_sha256``).

    The weights file is verified against its recorded SHA-256 and left unchanged; the
    metadata is trusted as it is, so upgrade only files you trust.

    Returns
    -------
    Path
        The metadata file.

    Raises
    ------
    CheckpointError
        Not a checkpoint of this toolkit, not format 1, or weights that do not match.
    """
    weights_path, meta_path = checkpoint_paths(ref)
    meta = _read_json(meta_path)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{meta_path}: not an LSTM checkpoint of this toolkit")
    if meta.get("format_version") != 1:
        raise CheckpointError(f"{meta_path}: format version {meta.get('format_version')!r}, "
                              "only version 1 is upgraded")
    if not weights_path.is_file() or file_sha256(weights_path) != meta.get("weights_sha256"):
        raise CheckpointError(f"{weights_path}: missing, or its SHA-256 differs from the one "
                              f"recorded in {meta_path.name}; not upgraded")
    meta["format_version"] = FORMAT_VERSION
    meta.pop("integrity_sha256", None)
    meta["integrity_sha256"] = integrity_digest(meta)
    write_json(meta_path, meta, indent=2)
    return meta_path
