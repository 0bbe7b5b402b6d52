"""The trained network in float64 NumPy: batched over windows, and streaming one sample a step.

Streaming a 12 x 5 window through eager PyTorch costs about 150 us a sample on this CPU. Here:

- each sample's input projection ``W_ih x + b`` is computed once;
- *pipelined windows* (:class:`StreamState`): the ``seq_len`` windows a new sample belongs to
  are advanced together by one LSTM step each, so a step is one small matrix-matrix product
  instead of ``seq_len - 1`` dependent matrix-vector products, and the window ending now comes
  out complete. Every window still starts from the zero state (the reference's windowed
  network, not a stateful one); the arithmetic per window is the batched one of
  :meth:`NumpyLSTM.windows`, so ``Estimator.run`` equals the ``step`` loop to rounding (float64).

Sigmoid is evaluated as ``0.5 + 0.5 tanh(x / 2)``: the rows of the sigmoid gates are pre-scaled
by 1/2 and reordered to (input, forget, output, cell), so one ``tanh`` over all 4H
pre-activations gives every gate (exact in real arithmetic; ``tanh`` never overflows the way
``exp`` can).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from estimators.lstm.network_names import WEIGHT_NAMES


class NumpyLSTM:
    """Float64 forward pass of :class:`estimators.lstm.network.LateralVelocityLSTM`.

    Parameters
    ----------
    weights : mapping
        Canonical weights (:data:`WEIGHT_NAMES`, PyTorch gate order i, f, g, o), any float
        dtype.
    """

    def __init__(self, weights: Mapping[str, np.ndarray]) -> None:
        missing = [k for k in WEIGHT_NAMES if k not in weights]
        if missing:
            raise ValueError(f"weights lack {missing}")
        w = {k: np.asarray(weights[k], dtype=np.float64) for k in WEIGHT_NAMES}
        four_h, self.n_inputs = w["lstm.weight_ih"].shape
        h = four_h // 4
        self.hidden_size = h
        # PyTorch order (i, f, g, o) -> (i, f, o, g): the sigmoid gates become one slice.
        order = np.r_[0:2 * h, 3 * h:4 * h, 2 * h:3 * h]
        scale = np.r_[np.full(3 * h, 0.5), np.ones(h)]

        def rows(a: np.ndarray) -> np.ndarray:
            return a[order] * (scale[:, None] if a.ndim == 2 else scale)

        self.w_ih_t = np.ascontiguousarray(rows(w["lstm.weight_ih"]).T)  # (C, 4H)
        self.w_hh_t = np.ascontiguousarray(rows(w["lstm.weight_hh"]).T)  # (H, 4H)
        self.bias = rows(w["lstm.bias"])
        self.dense_t = np.ascontiguousarray(w["dense.weight"].T)  # (H, D)
        self.dense_b = w["dense.bias"]
        self.out_w = np.ascontiguousarray(w["out.weight"][0])  # (D,)
        self.out_b = float(w["out.bias"][0])

    def project(self, xn: np.ndarray) -> np.ndarray:
        """Input projection of normalized samples: (..., C) -> (..., 4H) (reordered, scaled)."""
        return xn @ self.w_ih_t + self.bias

    def cell(self, xp: np.ndarray, h: np.ndarray | None, c: np.ndarray | None
             ) -> tuple[np.ndarray, np.ndarray]:
        """One LSTM step on a batch: projected inputs ``xp`` (B, 4H), state ``h``, ``c``
        (B, H); ``None`` is the zero state (its recurrent product is exactly zero, skipped)."""
        hs = self.hidden_size
        a = np.tanh(xp if h is None else xp + h @ self.w_hh_t)
        sig = a[..., :3 * hs]
        sig *= 0.5
        sig += 0.5
        c_new = sig[..., :hs] * a[..., 3 * hs:]
        if c is not None:
            c_new += sig[..., hs:2 * hs] * c
        return sig[..., 2 * hs:] * np.tanh(c_new), c_new

    def head(self, h: np.ndarray) -> np.ndarray:
        """Dense ReLU layer and output unit: (B, H) -> vy (B,) [m/s]."""
        return np.maximum(h @ self.dense_t + self.dense_b, 0.0) @ self.out_w + self.out_b

    def windows(self, xp: np.ndarray) -> np.ndarray:
        """vy [m/s] of windows of projected inputs ``xp`` (B, seq_len, 4H), zero initial state."""
        h = c = None
        for k in range(xp.shape[1]):
            h, c = self.cell(xp[:, k], h, c)
        return self.head(h)

    def sliding(self, xp: np.ndarray, seq_len: int) -> np.ndarray:
        """vy [m/s] of every window of a stream: window ``j`` is ``xp[j : j + seq_len]``.

        ``xp`` (n + seq_len - 1, 4H) -> (n,); the windows are never materialized.
        """
        n = len(xp) - seq_len + 1
        h = c = None
        for k in range(seq_len):
            h, c = self.cell(xp[k:k + n], h, c)
        return self.head(h)

    def __call__(self, xn: np.ndarray) -> np.ndarray:
        """vy [m/s] of normalized windows ``xn`` (B, seq_len, C)."""
        return self.windows(self.project(xn))


class StreamState:
    """Pipelined windows for streaming: the states of the ``seq_len - 1`` windows in flight.

    Row ``j`` of :attr:`h` / :attr:`c` is the state of the window that has consumed ``j``
    samples (row 0 is the zero state of the window that starts with the next sample).

    Parameters
    ----------
    net : NumpyLSTM
    seq_len : int
        Window length [samples].
    """

    def __init__(self, net: NumpyLSTM, seq_len: int) -> None:
        self.net = net
        self.seq_len = seq_len
        self.h = np.zeros((seq_len, net.hidden_size))
        self.c = np.zeros((seq_len, net.hidden_size))
        self.started = False

    def prime(self, xp: np.ndarray) -> None:
        """Fill the pipeline as if the stream had held its first sample (projection ``xp``,
        shape (4H,)) forever before it: windows before the first are padded with it."""
        h = c = None
        for j in range(1, self.seq_len):
            h, c = self.net.cell(xp[None], h, c)
            self.h[j], self.c[j] = h[0], c[0]
        self.started = True

    def push(self, xp: np.ndarray) -> float:
        """Advance every window in flight by the sample with projection ``xp`` (4H,); return
        vy [m/s] of the window that ends with it."""
        if not self.started:
            self.prime(xp)
        # Row 0 holds zeros, so its recurrent product and forget term add exact zeros: one
        # uniform batched step serves the new window and those in flight.
        h_new, c_new = self.net.cell(np.broadcast_to(xp, (self.seq_len, len(xp))),
                                     self.h, self.c)
        vy = float(self.net.head(h_new[-1:])[0])
        # The window that consumed j + 1 samples moves to row j + 1; the finished one leaves.
        self.h[1:] = h_new[:-1]
        self.c[1:] = c_new[:-1]
        return vy
