"""ONNX export of a learned window-network checkpoint (needs torch and onnx).

One graph per checkpoint, whatever its architecture (``ffn``, ``tdnn``, ``gru``, ``tcn``) and
however many ensemble members it holds; everything the NumPy path computes from the window on
is inside it: the derived features, the input normalization, the mirror-symmetrized head of
every member, the members' Gaussian mixture, the log-variance bound and the target scale
``target_scale_m_s``. Graph inputs (float32, axis 0 the batch):

- ``window`` (batch, n_taps, n_channels): *raw* readings [SI] of :func:`window_channels` (the
  checkpoint's channels that its features use, in the checkpoint's order) at the checkpoint's
  taps, oldest first (tap delays in samples at 200 Hz, the last one 0: the current sample);
- ``physics`` (batch, n_taps, n_physics), hybrids only: the physics estimator's outputs at the
  same taps, :func:`physics_columns` of ``vy`` [m/s] and ``yaw_rate`` [rad/s]. The physics
  estimator itself (e.g. the EKF of ``hybrid_ekf``, the Luenberger observer of ``hybrid``) is
  not part of the graph: it runs beside it, and the graph covers the network's correction.

Graph outputs (batch,): ``vy`` [m/s] at the window's last sample (for a hybrid the physics vy at
tap 0 plus the correction), ``vy_var`` [m^2/s^2] (the network's predicted error variance) and,
for hybrids, ``vy_correction`` [m/s]. The model's metadata properties record the layout
(:func:`layout`). Not in the graph, as for the LSTM: holding a missing reading (the caller feeds
held values, see :meth:`WindowNetEstimator.held_readings`) and the padding of the first windows
of a stream with its first sample (:func:`stream_inputs` does both as ``run`` does).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from estimators.learned.checkpoint import LearnedCheckpoint, load
from estimators.learned.estimator import _LOG_VAR_LIMIT, WindowNetEstimator
from estimators.learned.features import (
    _KINEMATIC_NEEDS,
    PHYSICS_OUTPUTS,
    R_INNOVATION,
    VY_PHYSICS,
    VY_RATE,
    FeatureSpec,
)
from estimators.learned.torch_nets import WindowNet
from estimators.onnx_io import onnx_session, write_onnx
from vehicle.channels import unit_of

#: Sample rate the taps are counted in [Hz].
SAMPLE_RATE_HZ = 200.0


def window_channels(features: FeatureSpec) -> tuple[str, ...]:
    """The channels of the graph's ``window`` input, in the checkpoint's channel order: those
    that are network features or that a used derived feature is computed from."""
    names = set(features.names)
    need = {c for c in features.channels if c in names}
    if VY_RATE in names:
        need.update(_KINEMATIC_NEEDS)
    if R_INNOVATION in names:
        need.add("yaw_rate")
    return tuple(c for c in features.channels if c in need)


def physics_columns(features: FeatureSpec) -> tuple[str, ...]:
    """The physics estimator's outputs of the graph's ``physics`` input (empty: no input):
    ``vy`` for a hybrid (the base it corrects), then ``yaw_rate`` if the innovation is a
    feature."""
    if features.physics is None:
        return ()
    return ("vy", "yaw_rate") if R_INNOVATION in features.names else ("vy",)


class _LearnedGraph(nn.Module):
    """Raw SI window (and physics outputs) -> vy, vy_var (and the correction), float32."""

    def __init__(self, ckpt: LearnedCheckpoint) -> None:
        super().__init__()
        feats = ckpt.features
        self.names = feats.names
        self.channels = window_channels(feats)
        self.physics = physics_columns(feats)
        self.hybrid = feats.physics is not None
        nets = []
        for weights in ckpt.weights:
            net = WindowNet(ckpt.arch)
            with torch.no_grad():
                for name, param in net.named_weights().items():
                    param.copy_(torch.from_numpy(np.asarray(weights[name], dtype=np.float32)))
            nets.append(net)
        self.nets = nn.ModuleList(nets)
        f32 = torch.float32
        self.register_buffer("mean", torch.tensor(ckpt.normalization.mean, dtype=f32))
        self.register_buffer("std", torch.tensor(ckpt.normalization.std, dtype=f32))
        self.register_buffer("parity", torch.tensor(feats.parity, dtype=f32))
        self.scale = float(ckpt.target_scale_m_s)

    def forward(self, window: torch.Tensor, physics: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, ...]:
        cols = {c: window[:, :, i] for i, c in enumerate(self.channels)}
        if VY_RATE in self.names:
            cols[VY_RATE] = cols["ay"] - cols["yaw_rate"] * cols["vx"]
        phys = {} if physics is None else {k: physics[:, :, i]
                                           for i, k in enumerate(self.physics)}
        if self.hybrid:
            cols[VY_PHYSICS] = phys["vy"]
        if R_INNOVATION in self.names:
            cols[R_INNOVATION] = cols["yaw_rate"] - phys["yaw_rate"]
        x = (torch.stack([cols[n] for n in self.names], dim=2) - self.mean) / self.std
        mirrored = x * self.parity
        means, variances = [], []
        for net in self.nets:  # estimator.symmetric_head, member by member
            g, gm = net(x), net(mirrored)
            means.append(0.5 * (g[:, 0] - gm[:, 0]))
            log_var = torch.clamp(0.5 * (g[:, 1] + gm[:, 1]), -_LOG_VAR_LIMIT, _LOG_VAR_LIMIT)
            variances.append(torch.exp(log_var))
        if len(means) == 1:
            m, var = means[0], variances[0]
        else:
            ms = torch.stack(means)
            m = ms.mean(dim=0)
            var = torch.stack(variances).mean(dim=0) + ((ms - m) ** 2).mean(dim=0)
        correction, vy_var = self.scale * m, self.scale ** 2 * var
        if not self.hybrid:
            return correction, vy_var
        return cols[VY_PHYSICS][:, -1] + correction, vy_var, correction


def torch_module(ckpt: LearnedCheckpoint) -> nn.Module:
    """The module that is exported (raw inputs -> outputs), in eval mode, float32."""
    return _LearnedGraph(ckpt).eval()


def output_names(features: FeatureSpec) -> tuple[str, ...]:
    """The graph's outputs, in order."""
    return ("vy", "vy_var", "vy_correction") if features.physics is not None else ("vy", "vy_var")


def layout(ckpt: LearnedCheckpoint) -> dict[str, Any]:
    """The graph's inputs and outputs: names, shapes, channel order, taps, units (JSON-ready)."""
    feats = ckpt.features
    inputs: dict[str, Any] = {"window": {
        "shape": ["batch", len(feats.taps), len(window_channels(feats))],
        "channels": list(window_channels(feats)),
        "units": [unit_of(c) for c in window_channels(feats)]}}
    if physics_columns(feats):
        inputs["physics"] = {
            "shape": ["batch", len(feats.taps), len(physics_columns(feats))],
            "columns": list(physics_columns(feats)),
            "units": [{"vy": "m/s", "yaw_rate": "rad/s"}[k] for k in physics_columns(feats)],
            "estimator": feats.physics, "estimator_params": dict(feats.physics_params)}
    outputs = {"vy": "m/s", "vy_var": "m^2/s^2"}
    if feats.physics is not None:
        outputs["vy_correction"] = "m/s"
    return {"inputs": inputs, "taps_samples": list(feats.taps),
            "sample_rate_hz": SAMPLE_RATE_HZ, "features": list(feats.names),
            "outputs": outputs, "members": len(ckpt.weights), "arch": ckpt.arch.to_json()}


def _example_inputs(ckpt: LearnedCheckpoint, batch: int = 1) -> dict[str, torch.Tensor]:
    feats = ckpt.features
    out = {"window": torch.zeros(batch, len(feats.taps), len(window_channels(feats)))}
    if physics_columns(feats):
        out["physics"] = torch.zeros(batch, len(feats.taps), len(physics_columns(feats)))
    return out


def export_onnx(checkpoint: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write a learned checkpoint as an ONNX model to ``out`` (dynamic batch size).

    Parameters
    ----------
    checkpoint : str or path-like
        Shipped name (``hybrid``, ``hybrid_ekf``, ``ffn``, ``portable``, ``tdnn``, ``gru``,
        ``tcn``) or a checkpoint of :mod:`estimators.learned.checkpoint`.
    out : path-like
        The ``.onnx`` file to write; its metadata properties hold :func:`layout` (``layout``,
        JSON), the checkpoint's weights SHA-256 and the physics estimator (hybrids).

    Returns
    -------
    Path
        ``out``.

    See Also
    --------
    estimators.onnx_export.export_onnx : the entry point for every learned checkpoint kind.
    """
    ckpt = load(checkpoint)
    lay = layout(ckpt)
    props = {"layout": json.dumps(lay), "weights_sha256": ckpt.metadata["weights_sha256"],
             "input_units": "SI (data contract), raw (features and normalization are in the "
                            "graph)",
             "output": ", ".join(f"{k} [{u}]" for k, u in lay["outputs"].items()),
             "physics": ckpt.features.physics or ""}
    return write_onnx(torch_module(ckpt), _example_inputs(ckpt),
                      output_names(ckpt.features), props, out)


def stream_inputs(estimator: WindowNetEstimator, stream: Any) -> dict[str, np.ndarray]:
    """The graph's inputs for every sample of ``stream``, as the estimator's ``run`` sees them.

    Parameters
    ----------
    estimator : WindowNetEstimator
        The estimator of the exported checkpoint (it is reset; its physics estimator runs).
    stream : DataFrame
        ``t`` [s] and the checkpoint's channels [SI].

    Returns
    -------
    dict of str -> ndarray (float32)
        ``window`` (n, n_taps, n_channels) and, for a hybrid, ``physics`` (n, n_taps,
        n_physics): held readings, the first sample repeated before the stream's start.
    """
    _, z, phys = estimator.held_readings(stream)
    feats = estimator.model_.features
    rows = estimator.model_.tap_rows
    idx = np.arange(len(z))[:, None] + rows

    def windows(a: np.ndarray) -> np.ndarray:
        padded = np.concatenate([np.repeat(a[:1], feats.history, axis=0), a])
        return np.ascontiguousarray(padded[idx], dtype=np.float32)

    cols = [feats.channels.index(c) for c in window_channels(feats)]
    out = {"window": windows(z[:, cols])}
    if physics_columns(feats):
        assert phys is not None
        out["physics"] = windows(phys[:, [PHYSICS_OUTPUTS.index(k)
                                          for k in physics_columns(feats)]])
    return out


def compare(estimator: WindowNetEstimator, onnx_path: str | os.PathLike, stream: Any,
            session: Any = None) -> dict[str, float]:
    """onnxruntime on ``stream``'s windows against the estimator's NumPy ``run``.

    Parameters
    ----------
    estimator : WindowNetEstimator
    onnx_path : path-like
        The estimator's checkpoint exported by :func:`export_onnx`.
    stream : DataFrame
    session : onnxruntime.InferenceSession, optional
        Reused instead of opening ``onnx_path``.

    Returns
    -------
    dict
        ``vy_m_s``: max |vy_onnx - vy_numpy| [m/s]; ``vy_var_rel``: max |var_onnx / var_numpy
        - 1| [1]; ``vy_var_m2_s2``: max |var_onnx - var_numpy| [m^2/s^2]; ``vy_var_min``: the
        smallest NumPy vy_var [m^2/s^2]; ``n``: samples compared.
    """
    ref = estimator.run(stream)
    inputs = stream_inputs(estimator, stream)
    session = session if session is not None else onnx_session(onnx_path)
    vy, var = session.run(["vy", "vy_var"], inputs)
    ref_var = ref["vy_var"].to_numpy()
    return {"vy_m_s": float(np.max(np.abs(vy - ref["vy"].to_numpy()))),
            "vy_var_rel": float(np.max(np.abs(var / ref_var - 1.0))),
            "vy_var_m2_s2": float(np.max(np.abs(var - ref_var))),
            "vy_var_min": float(np.min(ref_var)), "n": len(ref)}


__all__ = ["SAMPLE_RATE_HZ", "compare", "export_onnx", "layout", "output_names",
           "physics_columns", "stream_inputs", "torch_module", "window_channels"]
