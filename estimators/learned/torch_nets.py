"""The architectures of :mod:`estimators.learned.networks` in PyTorch (training only).

The modules hold their weights under the names of :func:`networks.weight_shapes`, so
:func:`to_numpy` gives a checkpoint's tensors directly and :class:`networks.NumpyNet` reproduces
the forward pass in float64 NumPy (tested to float32 rounding).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from estimators.learned.networks import N_OUTPUTS, ArchSpec, weight_shapes


class WindowNet(nn.Module):
    """Normalized windows (B, n_taps, n_features) -> raw outputs (B, 2): mean, log-variance.

    Parameters
    ----------
    spec : ArchSpec
    """

    def __init__(self, spec: ArchSpec) -> None:
        super().__init__()
        self.spec = spec
        f, h, k = spec.n_features, spec.hidden, spec.kernel
        if spec.kind == "ffn":
            sizes = [f * spec.n_taps] + [h] * spec.layers
            self.hidden_layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1],
                                                                                 sizes[1:],
                                                                                 strict=True))
            self.out = nn.Linear(sizes[-1], N_OUTPUTS)
        elif spec.kind == "tdnn":
            chans = [f] + [h] * spec.layers
            self.convs = nn.ModuleList(nn.Conv1d(a, b, k) for a, b in zip(chans[:-1], chans[1:],
                                                                          strict=True))
            self.out = nn.Linear(h * spec.tdnn_out_len(), N_OUTPUTS)
        elif spec.kind == "gru":
            self.gru = nn.GRU(f, h, num_layers=1, batch_first=True)
            self.out = nn.Linear(h, N_OUTPUTS)
        else:
            self.inp = nn.Linear(f, h)
            self.blocks = nn.ModuleList(nn.Conv1d(h, h, k, dilation=2 ** i)
                                        for i in range(spec.layers))
            self.out = nn.Linear(h, N_OUTPUTS)
        with torch.no_grad():  # start the log-variance head near 0 (unit normalized variance)
            self.out.weight[1].mul_(0.1)
            self.out.bias.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Raw outputs (B, 2) of windows ``x`` (B, n_taps, n_features)."""
        spec = self.spec
        if spec.kind == "ffn":
            h = x.flatten(1)  # not len(x): an ONNX trace keeps the batch dynamic
            for layer in self.hidden_layers:
                h = torch.tanh(layer(h))
        elif spec.kind == "tdnn":
            h = x.transpose(1, 2)
            for conv in self.convs:
                h = torch.tanh(conv(h))
            h = h.flatten(1)
        elif spec.kind == "gru":
            seq, _ = self.gru(x)
            h = seq[:, -1]
        else:
            h = self.inp(x).transpose(1, 2)  # (B, H, T)
            for block in self.blocks:
                y = torch.tanh(block(h))
                h = h[:, :, h.shape[2] - y.shape[2]:] + y
            h = h[:, :, -1]
        return self.out(h)

    def named_weights(self) -> dict[str, torch.Tensor]:
        """Weights under the canonical names of :func:`networks.weight_shapes`."""
        spec = self.spec
        out: dict[str, torch.Tensor] = {}
        if spec.kind == "ffn":
            for i, layer in enumerate(self.hidden_layers):
                out[f"l{i}.weight"], out[f"l{i}.bias"] = layer.weight, layer.bias
        elif spec.kind == "tdnn":
            for i, conv in enumerate(self.convs):
                out[f"c{i}.weight"], out[f"c{i}.bias"] = conv.weight, conv.bias
        elif spec.kind == "gru":
            out.update({"gru.weight_ih": self.gru.weight_ih_l0,
                        "gru.weight_hh": self.gru.weight_hh_l0,
                        "gru.bias_ih": self.gru.bias_ih_l0, "gru.bias_hh": self.gru.bias_hh_l0})
        else:
            out["inp.weight"], out["inp.bias"] = self.inp.weight, self.inp.bias
            for i, block in enumerate(self.blocks):
                out[f"b{i}.weight"], out[f"b{i}.bias"] = block.weight, block.bias
        out["out.weight"], out["out.bias"] = self.out.weight, self.out.bias
        return out


def to_numpy(net: WindowNet) -> dict[str, np.ndarray]:
    """The network's weights, float32, canonical names (a checkpoint's tensors)."""
    weights = {k: v.detach().cpu().to(torch.float32).numpy().copy()
               for k, v in net.named_weights().items()}
    shapes = weight_shapes(net.spec)
    assert {k: v.shape for k, v in weights.items()} == shapes
    return weights
