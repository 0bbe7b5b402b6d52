"""ONNX export of a learned estimator's network: one entry point, dispatched by checkpoint kind.

:func:`export_onnx` takes a shipped name (the registered learned estimators ``lstm``, ``lstm5``
and ``hybrid``, ``hybrid_ekf``, ``ffn``, ``portable``, ``tdnn``, ``gru``, ``tcn``) or a
checkpoint path, reads its format marker and hands it to the exporter of its kind:

- an LSTM checkpoint (:mod:`estimators.lstm.checkpoint`): :mod:`estimators.lstm.export`;
- a learned window-network checkpoint (:mod:`estimators.learned.checkpoint`, single network or
  ensemble, with or without a physics estimator): :mod:`estimators.learned.export`.

Both write the model through :func:`estimators.onnx_io.write_onnx` (TorchScript exporter, opset
:data:`~estimators.onnx_io.OPSET`, dynamic batch axis, metadata properties, ``onnx.checker``,
written atomically). Needs torch and onnx; onnxruntime runs the result
(:func:`estimators.onnx_io.onnx_session`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path


class OnnxExportError(ValueError):
    """The reference is neither a known name nor an exportable checkpoint (message says why)."""


def known_names() -> tuple[str, ...]:
    """The shipped checkpoints' names (each the registered estimator of the same name)."""
    from estimators.learned.checkpoint import SHIPPED as LEARNED
    from estimators.lstm.checkpoint import SHIPPED as LSTM

    return (*LSTM, *LEARNED)


def checkpoint_kind(ref: str | os.PathLike) -> str:
    """``"lstm"`` or ``"learned"``: the kind of checkpoint ``ref`` names.

    Parameters
    ----------
    ref : str or path-like
        A shipped name (:func:`known_names`) or a checkpoint (stem, ``.safetensors`` or
        ``.json``).

    Raises
    ------
    OnnxExportError
        Not a known name and no checkpoint metadata there, or a foreign format.
    estimators.lstm.checkpoint.CheckpointError
        A pickle-style file name (refused without opening it).
    """
    from estimators.learned import checkpoint as learned_ckpt
    from estimators.lstm import checkpoint as lstm_ckpt

    if isinstance(ref, str) and ref in lstm_ckpt.SHIPPED:
        return "lstm"
    if isinstance(ref, str) and ref in learned_ckpt.SHIPPED:
        return "learned"
    _, meta_path = lstm_ckpt.checkpoint_paths(ref)  # refuses pickle suffixes by name
    if not meta_path.is_file():
        raise OnnxExportError(f"{ref}: checkpoint not found ({meta_path} missing); not a "
                              f"learned estimator's name either (known: "
                              f"{', '.join(known_names())})")
    try:
        fmt = json.loads(meta_path.read_text(encoding="utf-8")).get("format")
    except (UnicodeDecodeError, json.JSONDecodeError, AttributeError) as exc:
        raise OnnxExportError(f"{meta_path}: not checkpoint metadata ({exc})") from None
    if fmt == lstm_ckpt.FORMAT:
        return "lstm"
    if fmt == learned_ckpt.FORMAT:
        return "learned"
    raise OnnxExportError(f"{meta_path}: format {fmt!r} is neither {lstm_ckpt.FORMAT!r} nor "
                          f"{learned_ckpt.FORMAT!r}")


def export_onnx(ref: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the network of checkpoint ``ref`` as an ONNX model to ``out``.

    Parameters
    ----------
    ref : str or path-like
        Shipped name (:func:`known_names`) or checkpoint path; its kind is read from its
        format marker (:func:`checkpoint_kind`).
    out : path-like
        The ``.onnx`` file to write (replaced if it exists: the caller decides whether it may).

    Returns
    -------
    Path
        ``out``.
    """
    if checkpoint_kind(ref) == "lstm":
        from estimators.lstm.export import export_onnx as export_lstm

        return export_lstm(ref, out)
    from estimators.learned.export import export_onnx as export_learned

    return export_learned(ref, out)
