"""The reference network in PyTorch (Kong et al. 2022, Table 2), one bias vector per gate.

``nn.LSTM`` carries two bias vectors per gate (``bias_ih`` and ``bias_hh``) and counts 81,025
parameters for the reference sizes; MATLAB, which the reference used, has one and counts 80,513.
Here ``bias_hh_l0`` is zero and frozen (``requires_grad=False``, never given to the optimizer, so
its gradient stays ``None`` and Adam never moves it); the only trained LSTM bias is
``bias_ih_l0``. :func:`parameter_count` counts trainable parameters only, and checkpoints store
the single bias as ``lstm.bias``.

Canonical weight names (also the keys of checkpoint files and of :mod:`inference`), gate order
input, forget, cell, output (PyTorch's):

- ``lstm.weight_ih`` (4H, C), ``lstm.weight_hh`` (4H, H), ``lstm.bias`` (4H,)
- ``dense.weight`` (D, H), ``dense.bias`` (D,), ``out.weight`` (1, D), ``out.bias`` (1,)
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from estimators.lstm.network_names import WEIGHT_NAMES

__all__ = ["WEIGHT_NAMES", "LateralVelocityLSTM", "parameter_count"]


class LateralVelocityLSTM(nn.Module):
    """Window of normalized sensor samples -> lateral velocity [m/s].

    Parameters
    ----------
    n_inputs : int
        Channels per sample (12 for the reference).
    hidden_size : int
        LSTM units (128).
    dense_size : int
        Units of the ReLU dense layer (64).

    Notes
    -----
    Initialisation follows MATLAB's defaults (the reference's tool): Glorot-uniform input and
    dense weights, orthogonal recurrent weights, forget-gate bias 1 and the other biases 0.
    """

    def __init__(self, n_inputs: int = 12, hidden_size: int = 128, dense_size: int = 64) -> None:
        super().__init__()
        self.lstm = nn.LSTM(n_inputs, hidden_size, num_layers=1, batch_first=True)
        self.dense = nn.Linear(hidden_size, dense_size)
        self.out = nn.Linear(dense_size, 1)
        h = hidden_size
        with torch.no_grad():
            nn.init.xavier_uniform_(self.lstm.weight_ih_l0)
            nn.init.orthogonal_(self.lstm.weight_hh_l0)
            self.lstm.bias_ih_l0.zero_()
            self.lstm.bias_ih_l0[h:2 * h] = 1.0  # forget gate
            self.lstm.bias_hh_l0.zero_()
            for layer in (self.dense, self.out):
                nn.init.xavier_uniform_(layer.weight)
                layer.bias.zero_()
        self.lstm.bias_hh_l0.requires_grad_(False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (batch, seq_len, n_inputs), normalized -> vy (batch,) [m/s]."""
        seq, _ = self.lstm(x)
        return self.out(torch.relu(self.dense(seq[:, -1]))).squeeze(-1)

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters the optimizer updates (every one but the frozen ``bias_hh``)."""
        return [p for p in self.parameters() if p.requires_grad]

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Trained weights under their canonical names, float32 (see the module notes)."""
        if torch.any(self.lstm.bias_hh_l0 != 0):
            raise RuntimeError("bias_hh_l0 must stay zero (one bias vector per gate)")
        tensors = {
            "lstm.weight_ih": self.lstm.weight_ih_l0, "lstm.weight_hh": self.lstm.weight_hh_l0,
            "lstm.bias": self.lstm.bias_ih_l0, "dense.weight": self.dense.weight,
            "dense.bias": self.dense.bias, "out.weight": self.out.weight, "out.bias": self.out.bias,
        }
        return {k: v.detach().cpu().to(torch.float32).numpy().copy() for k, v in tensors.items()}

    @classmethod
    def from_numpy(cls, weights: dict[str, np.ndarray]) -> LateralVelocityLSTM:
        """Build a network from canonical weights (the inverse of :meth:`to_numpy`)."""
        four_h, n_inputs = weights["lstm.weight_ih"].shape
        net = cls(n_inputs, four_h // 4, weights["dense.weight"].shape[0])
        with torch.no_grad():
            net.lstm.weight_ih_l0.copy_(torch.from_numpy(weights["lstm.weight_ih"]))
            net.lstm.weight_hh_l0.copy_(torch.from_numpy(weights["lstm.weight_hh"]))
            net.lstm.bias_ih_l0.copy_(torch.from_numpy(weights["lstm.bias"]))
            net.lstm.bias_hh_l0.zero_()
            net.dense.weight.copy_(torch.from_numpy(weights["dense.weight"]))
            net.dense.bias.copy_(torch.from_numpy(weights["dense.bias"]))
            net.out.weight.copy_(torch.from_numpy(weights["out.weight"]))
            net.out.bias.copy_(torch.from_numpy(weights["out.bias"]))
        return net


def parameter_count(net: nn.Module) -> int:
    """Trainable parameters (one bias vector per gate): 80,513 for the reference sizes."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)
