"""Checkpoints of the learned estimators: ``NAME.safetensors`` + ``NAME.json``; no pickle.

The JSON holds the format marker, the architecture (:class:`networks.ArchSpec`), the features
(:class:`features.FeatureSpec`), the input normalization, the target scale, the provenance of
training (dataset hash, command, split, epochs, losses, seed), the SHA-256 of the weights file
and ``integrity_sha256``, a SHA-256 over every metadata field that determines the output
(:data:`COVERED_KEYS`: architecture, features, normalization, target scale, members and the
weights' hash), so that an edited normalization or target scale is refused instead of run.
:func:`load` checks the format, the integrity hash, the weights' hash (before parsing any
tensor), then every tensor's name, shape, dtype and finiteness; a failure raises
:class:`LearnedCheckpointError` naming the file and the reason. A version-1 file (no integrity
hash) is refused; :func:`upgrade` adds the hash to a file you trust.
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
from estimators.learned.features import FeatureSpec
from estimators.learned.networks import ArchSpec, parameter_count, weight_shapes
from estimators.lstm.windows import Normalization

FORMAT = "lateral-velocity-toolkit/learned-checkpoint"
#: Version 2 added ``integrity_sha256`` (version 1 files are refused, see :func:`upgrade`).
FORMAT_VERSION = 2
#: Metadata fields that determine the output, covered by ``integrity_sha256``.
COVERED_KEYS = ("format", "format_version", "arch", "features", "feature_names",
                "normalization", "target_scale_m_s", "members", "weights_sha256")
_INTEGRITY_DOMAIN = b"lateral-velocity-toolkit/learned-checkpoint-integrity/v2\n"
#: Checkpoints shipped as package data (``estimators/learned/data``).
SHIPPED = ("hybrid", "hybrid_ekf", "ffn", "portable", "tdnn", "gru", "tcn")


class LearnedCheckpointError(ValueError):
    """A file is not a valid learned-estimator checkpoint (the message says why)."""


@dataclass(frozen=True)
class LearnedCheckpoint:
    """A loaded checkpoint.

    Attributes
    ----------
    arch : ArchSpec
    features : FeatureSpec
    normalization : Normalization
        Of the features (``features.names`` order).
    target_scale_m_s : float
        The network's normalized target times this is the vy correction [m/s].
    weights : list of dict of str -> ndarray (float32)
        One weight set per ensemble member (one for a single network).
    metadata : dict
        The JSON, as written.
    """

    arch: ArchSpec
    features: FeatureSpec
    normalization: Normalization
    target_scale_m_s: float
    weights: list[dict[str, np.ndarray]]
    metadata: dict[str, Any]


def data_dir() -> Path:
    """Folder of the shipped checkpoints."""
    return Path(str(resources.files("estimators.learned") / "data"))


def paths(ref: str | os.PathLike) -> tuple[Path, Path]:
    """(weights, metadata) files of a shipped name, a stem or either file."""
    if isinstance(ref, str) and ref in SHIPPED:
        stem = data_dir() / ref
    else:
        p = Path(ref)
        stem = p.with_suffix("") if p.suffix in (".safetensors", ".json") else p
    return stem.with_name(stem.name + ".safetensors"), stem.with_name(stem.name + ".json")


def save(ref: str | os.PathLike, arch: ArchSpec, features: FeatureSpec, norm: Normalization,
         target_scale_m_s: float,
         weights: dict[str, np.ndarray] | list[dict[str, np.ndarray]],
         provenance: dict[str, Any]) -> Path:
    """Write a checkpoint atomically (each file via a rename); returns the weights file.

    ``weights`` is one weight set, or a list of them (an ensemble: tensors ``m{k}.NAME``).
    """
    w_path, m_path = paths(ref)
    shapes = weight_shapes(arch)
    members = weights if isinstance(weights, list) else [weights]
    arrays = {f"{_prefix(i, len(members))}{k}": np.ascontiguousarray(w[k], dtype=np.float32)
              for i, w in enumerate(members) for k in shapes}
    def make_meta(weights_sha256: str) -> dict[str, Any]:
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "arch": arch.to_json(),
                "features": features.to_json(), "feature_names": list(features.names),
                "normalization": norm.to_json(), "target_scale_m_s": float(target_scale_m_s),
                "members": len(members),
                "parameter_count": parameter_count(arch) * len(members), **provenance,
                "weights_file": w_path.name, "weights_sha256": weights_sha256}

    def sealed(weights_sha256: str) -> dict[str, Any]:
        meta = make_meta(weights_sha256)
        meta["integrity_sha256"] = integrity_digest(meta)
        return meta

    save_pair(w_path, m_path, arrays, FORMAT, sealed, indent=1)
    return w_path


def integrity_digest(meta: dict[str, Any]) -> str:
    """SHA-256 of the output-determining fields :data:`COVERED_KEYS` of checkpoint metadata
    (:func:`estimators.checkpoint_io.metadata_digest`)."""
    return metadata_digest(meta, COVERED_KEYS, _INTEGRITY_DOMAIN)


def upgrade(ref: str | os.PathLike) -> Path:
    """Add ``integrity_sha256`` to a version-1 checkpoint you trust (in place, atomically).

    Returns the metadata file. The weights' hash is checked first: a file whose weights do not
    match its metadata is not sealed.
    """
    w_path, m_path = paths(ref)
    meta = json.loads(m_path.read_text(encoding="utf-8"))
    if meta.get("format") != FORMAT or meta.get("format_version") != 1:
        raise LearnedCheckpointError(f"{m_path}: not a version-1 learned checkpoint")
    if file_sha256(w_path) != meta.get("weights_sha256"):
        raise LearnedCheckpointError(f"{w_path}: weights differ from the metadata's hash")
    meta["format_version"] = FORMAT_VERSION
    meta["integrity_sha256"] = integrity_digest(meta)
    write_json(m_path, meta, indent=1)
    return m_path


def load(ref: str | os.PathLike) -> LearnedCheckpoint:
    """Load and verify a checkpoint (shipped name, stem or either file).

    Raises
    ------
    LearnedCheckpointError
        Missing file, foreign format, hash mismatch, bad tensor (the message says which).
    """
    w_path, m_path = paths(ref)
    for p in (m_path, w_path):
        if not p.is_file():
            raise LearnedCheckpointError(f"{p}: checkpoint file not found")
    try:
        meta = json.loads(m_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LearnedCheckpointError(f"{m_path}: not JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise LearnedCheckpointError(f"{m_path}: not a learned-estimator checkpoint (format "
                                     f"marker {FORMAT!r} missing)")
    check_sealed(meta, m_path, COVERED_KEYS, _INTEGRITY_DOMAIN, FORMAT_VERSION,
                 "estimators.learned.checkpoint.upgrade", LearnedCheckpointError)
    digest = file_sha256(w_path)
    if digest != meta.get("weights_sha256"):
        raise LearnedCheckpointError(f"{w_path}: SHA-256 {digest[:12]}... differs from the one "
                                     f"recorded in {m_path.name}: corrupted or swapped weights")
    try:
        arch = ArchSpec.from_json(meta["arch"])
        features = FeatureSpec.from_json(meta["features"])
        norm = Normalization.from_json(meta["normalization"], features.names)
        scale = float(meta["target_scale_m_s"])
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"target_scale_m_s must be > 0, got {scale!r}")
        if arch.n_features != len(features.names) or arch.n_taps != len(features.taps):
            raise ValueError("arch and features disagree on the window shape")
    except (KeyError, TypeError, ValueError) as exc:
        raise LearnedCheckpointError(f"{m_path}: invalid metadata ({exc})") from None
    from safetensors.numpy import load_file

    weights = load_file(str(w_path))
    n = meta.get("members", 1)
    if not (isinstance(n, int) and n >= 1):
        raise LearnedCheckpointError(f"{m_path}: members must be an int >= 1, got {n!r}")
    shapes = {f"{_prefix(i, n)}{k}": v for i in range(n) for k, v in weight_shapes(arch).items()}
    if set(weights) != set(shapes):
        raise LearnedCheckpointError(f"{w_path}: tensors {sorted(weights)}, expected "
                                     f"{sorted(shapes)}")
    for name, shape in shapes.items():
        w = weights[name]
        if tuple(w.shape) != shape or w.dtype != np.float32 or not np.all(np.isfinite(w)):
            raise LearnedCheckpointError(f"{w_path}: {name} is {w.dtype}{tuple(w.shape)}, "
                                         f"expected finite float32{shape}")
    members = [{k: weights[f"{_prefix(i, n)}{k}"] for k in weight_shapes(arch)}
               for i in range(n)]
    return LearnedCheckpoint(arch, features, norm, scale, members, meta)


def _prefix(member: int, n_members: int) -> str:
    # A single network keeps the plain names; ensemble members are m0., m1., ...
    return "" if n_members == 1 else f"m{member}."
