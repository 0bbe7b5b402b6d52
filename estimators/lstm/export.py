"""ONNX export of an LSTM checkpoint (needs torch and onnx; onnxruntime runs the result).

The exported graph is self-contained: input ``window`` (batch, seq_len, n_channels) float32 of
*raw* sensor values in SI units (channels in the checkpoint's order, oldest sample first); the
checkpoint's normalization is part of the graph; output ``vy`` (batch,) float32 [m/s] at the
window's last sample. The plausibility bound of the estimator (``max_sideslip_deg``) and the
handling of missing measurements are not part of the graph.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch
from torch import nn

from estimators.lstm.checkpoint import Checkpoint, load_checkpoint
from estimators.lstm.network import LateralVelocityLSTM
from estimators.onnx_io import OPSET, onnx_session, write_onnx

__all__ = ["OPSET", "compare", "export_onnx", "onnx_session", "torch_module"]


class _Normalized(nn.Module):
    """Normalization in front of the network: raw SI window -> vy."""

    def __init__(self, ckpt: Checkpoint) -> None:
        super().__init__()
        norm = ckpt.normalization
        self.net = LateralVelocityLSTM.from_numpy(ckpt.weights)
        self.register_buffer("mean", torch.tensor(norm.mean, dtype=torch.float32))
        self.register_buffer("inv_std", torch.tensor(1.0 / norm.std, dtype=torch.float32))

    def forward(self, window: torch.Tensor) -> torch.Tensor:
        return self.net((window - self.mean) * self.inv_std)


def torch_module(ckpt: Checkpoint) -> nn.Module:
    """The module that is exported (raw window -> vy), in eval mode, float32."""
    return _Normalized(ckpt).eval()


def export_onnx(checkpoint: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write ``checkpoint`` as an ONNX model to ``out`` (dynamic batch size).

    Parameters
    ----------
    checkpoint : str or path-like
        Shipped name (``lstm``, ``lstm5``) or checkpoint path.
    out : path-like
        The ``.onnx`` file to write; its metadata properties hold the channels, seq_len, and
        the checkpoint's weights SHA-256.

    Returns
    -------
    Path
        ``out``.

    See Also
    --------
    estimators.onnx_export.export_onnx : the entry point for every learned checkpoint kind.
    """
    ckpt = load_checkpoint(checkpoint)
    example = torch.zeros(1, ckpt.seq_len, len(ckpt.channels))
    props = {"channels": json.dumps(list(ckpt.channels)), "seq_len": str(ckpt.seq_len),
             "input_units": "SI (data contract), raw (normalization is in the graph)",
             "output": "vy [m/s]", "weights_sha256": ckpt.metadata["weights_sha256"]}
    return write_onnx(torch_module(ckpt), {"window": example}, ["vy"], props, out)


def compare(checkpoint: str | os.PathLike, onnx_path: str | os.PathLike,
            windows: np.ndarray) -> float:
    """Largest |onnxruntime - torch| [m/s] over raw ``windows`` (B, seq_len, C)."""
    ckpt = load_checkpoint(checkpoint)
    x = np.ascontiguousarray(windows, dtype=np.float32)
    with torch.no_grad():
        ref = torch_module(ckpt)(torch.from_numpy(x)).numpy()
    got = onnx_session(onnx_path).run(["vy"], {"window": x})[0]
    return float(np.max(np.abs(got - ref)))
