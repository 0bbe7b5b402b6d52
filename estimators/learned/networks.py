"""Window-network architectures: weight shapes and the float64 NumPy forward pass (no torch).

Every architecture maps a window of normalized features ``x`` (batch, n_taps, n_features),
oldest tap first, to two raw outputs (batch, 2): a mean and a log-variance, in the target's
normalized unit. :mod:`estimators.learned.estimator` symmetrizes them under mirroring; the
PyTorch modules of :mod:`estimators.learned.torch_nets` hold the same weights under the same
names, so a checkpoint is one flat dict of named arrays.

Architectures (``kind``):

- ``ffn`` -- feed-forward network on delayed inputs: the window flattened, ``layers`` tanh layers
  of ``hidden`` units, linear output;
- ``tdnn`` -- time-delay network: ``layers`` valid (unpadded) 1-D convolutions over the taps,
  kernel ``kernel``, tanh, then a linear output on the flattened remainder;
- ``gru`` -- one GRU layer of ``hidden`` units over the taps (zero initial state, PyTorch's gate
  equations), linear output on the last hidden state;
- ``tcn`` -- temporal convolution network: a 1x1 input projection to ``hidden`` channels, then
  ``layers`` residual blocks ``h <- h[-T':] + tanh(conv_d(h))`` with dilations 1, 2, 4, ...
  (causal, unpadded), linear output on the last time step.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

KINDS = ("ffn", "tdnn", "gru", "tcn")
#: Raw network outputs, in order: normalized mean and log-variance of the target.
N_OUTPUTS = 2


@dataclass(frozen=True)
class ArchSpec:
    """The shape of a window network.

    Parameters
    ----------
    kind : {"ffn", "tdnn", "gru", "tcn"}
    n_features : int
        Features per tap.
    n_taps : int
        Time steps in a window.
    hidden : int
        Units (ffn, gru) or channels (tdnn, tcn).
    layers : int
        Hidden layers (ffn), convolutions (tdnn) or residual blocks (tcn); ignored by gru.
    kernel : int
        Convolution kernel [taps] (tdnn, tcn).
    """

    kind: Literal["ffn", "tdnn", "gru", "tcn"]
    n_features: int
    n_taps: int
    hidden: int = 32
    layers: int = 2
    kernel: int = 3

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"ArchSpec.kind must be one of {KINDS}, got {self.kind!r}")
        for name in ("n_features", "n_taps", "hidden", "layers", "kernel"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"ArchSpec.{name} must be an int >= 1, got {value!r}")
        if self.kind == "tdnn" and self.tdnn_out_len() < 1:
            raise ValueError(f"ArchSpec: tdnn with {self.layers} layers of kernel {self.kernel}"
                             f" needs more than {self.n_taps} taps")
        if self.kind == "tcn" and self.receptive_field() > self.n_taps:
            raise ValueError(f"ArchSpec: tcn receptive field {self.receptive_field()} taps "
                             f"exceeds the window's {self.n_taps} taps")

    def tdnn_out_len(self) -> int:
        """Time steps left after the tdnn's valid convolutions."""
        return self.n_taps - self.layers * (self.kernel - 1)

    def receptive_field(self) -> int:
        """Taps the tcn's last output depends on."""
        return 1 + sum((self.kernel - 1) * 2 ** i for i in range(self.layers))

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> ArchSpec:
        """Inverse of :meth:`to_json`."""
        return cls(**dict(d))


def weight_shapes(spec: ArchSpec) -> dict[str, tuple[int, ...]]:
    """Name -> shape of every weight of ``spec`` (the checkpoint's tensors)."""
    f, t, h, k = spec.n_features, spec.n_taps, spec.hidden, spec.kernel
    shapes: dict[str, tuple[int, ...]] = {}
    if spec.kind == "ffn":
        n_in = f * t
        for i in range(spec.layers):
            shapes[f"l{i}.weight"], shapes[f"l{i}.bias"] = (h, n_in), (h,)
            n_in = h
        shapes["out.weight"], shapes["out.bias"] = (N_OUTPUTS, n_in), (N_OUTPUTS,)
    elif spec.kind == "tdnn":
        c_in = f
        for i in range(spec.layers):
            shapes[f"c{i}.weight"], shapes[f"c{i}.bias"] = (h, c_in, k), (h,)
            c_in = h
        shapes["out.weight"] = (N_OUTPUTS, h * spec.tdnn_out_len())
        shapes["out.bias"] = (N_OUTPUTS,)
    elif spec.kind == "gru":
        shapes.update({"gru.weight_ih": (3 * h, f), "gru.weight_hh": (3 * h, h),
                       "gru.bias_ih": (3 * h,), "gru.bias_hh": (3 * h,),
                       "out.weight": (N_OUTPUTS, h), "out.bias": (N_OUTPUTS,)})
    else:  # tcn
        shapes["inp.weight"], shapes["inp.bias"] = (h, f), (h,)
        for i in range(spec.layers):
            shapes[f"b{i}.weight"], shapes[f"b{i}.bias"] = (h, h, k), (h,)
        shapes["out.weight"], shapes["out.bias"] = (N_OUTPUTS, h), (N_OUTPUTS,)
    return shapes


def parameter_count(spec: ArchSpec) -> int:
    """Number of learned parameters of ``spec``."""
    return int(sum(np.prod(s) for s in weight_shapes(spec).values()))


def _conv_valid(x: np.ndarray, w: np.ndarray, b: np.ndarray, dilation: int) -> np.ndarray:
    # x (B, T, C), w (O, C, K): out[:, t] = b + sum_k w[:, :, k] x[:, t + k d], T' = T - d(K-1).
    k_size = w.shape[2]
    t_out = x.shape[1] - dilation * (k_size - 1)
    out = np.broadcast_to(b, (x.shape[0], t_out, len(b))).copy()
    for k in range(k_size):
        out += x[:, k * dilation:k * dilation + t_out] @ w[:, :, k].T
    return out


def _sigmoid(a: np.ndarray) -> np.ndarray:
    return 0.5 + 0.5 * np.tanh(0.5 * a)  # never overflows, unlike 1 / (1 + exp(-a))


class NumpyNet:
    """Float64 forward pass of a window network.

    Parameters
    ----------
    spec : ArchSpec
    weights : mapping
        Name -> array with the shapes of :func:`weight_shapes` (any float dtype).

    Raises
    ------
    ValueError
        A weight is missing, extra, of the wrong shape or non-finite (named in the message).
    """

    def __init__(self, spec: ArchSpec, weights: Mapping[str, np.ndarray]) -> None:
        shapes = weight_shapes(spec)
        extra = sorted(set(weights) - set(shapes))
        missing = sorted(set(shapes) - set(weights))
        if extra or missing:
            raise ValueError(f"{spec.kind} weights: missing {missing}, unexpected {extra}")
        w = {}
        for name, shape in shapes.items():
            a = np.asarray(weights[name], dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"{spec.kind} weight {name}: shape {a.shape}, expected {shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{spec.kind} weight {name} holds non-finite values")
            w[name] = a
        self.spec = spec
        self.w = w

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Raw outputs (B, 2) of normalized windows ``x`` (B, n_taps, n_features)."""
        spec, w = self.spec, self.w
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 3 or x.shape[1:] != (spec.n_taps, spec.n_features):
            raise ValueError(f"windows must have shape (batch, {spec.n_taps}, "
                             f"{spec.n_features}), got {x.shape}")
        if spec.kind == "ffn":
            h = x.reshape(len(x), -1)
            for i in range(spec.layers):
                h = np.tanh(h @ w[f"l{i}.weight"].T + w[f"l{i}.bias"])
        elif spec.kind == "tdnn":
            h = x
            for i in range(spec.layers):
                h = np.tanh(_conv_valid(h, w[f"c{i}.weight"], w[f"c{i}.bias"], 1))
            # Flattened channel-major, as torch's (B, C, T) -> (B, C*T).
            h = np.ascontiguousarray(h.transpose(0, 2, 1)).reshape(len(x), -1)
        elif spec.kind == "gru":
            hs = spec.hidden
            gi = x @ w["gru.weight_ih"].T + w["gru.bias_ih"]  # (B, T, 3H), gates r, z, n
            h = np.zeros((len(x), hs))
            for k in range(spec.n_taps):
                gh = h @ w["gru.weight_hh"].T + w["gru.bias_hh"]
                r = _sigmoid(gi[:, k, :hs] + gh[:, :hs])
                z = _sigmoid(gi[:, k, hs:2 * hs] + gh[:, hs:2 * hs])
                n = np.tanh(gi[:, k, 2 * hs:] + r * gh[:, 2 * hs:])
                h = n + z * (h - n)
        else:  # tcn
            h = x @ w["inp.weight"].T + w["inp.bias"]
            for i in range(spec.layers):
                d = 2 ** i
                y = np.tanh(_conv_valid(h, w[f"b{i}.weight"], w[f"b{i}.bias"], d))
                h = h[:, h.shape[1] - y.shape[1]:] + y
            h = h[:, -1]
        return h @ w["out.weight"].T + w["out.bias"]
