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
        if h is None:
            a = np.tanh(xp)
        else:  # in place: one (B, 4H) temporary instead of three
            a = h @ self.w_hh_t
            a += xp
            np.tanh(a, out=a)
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


class Float32StreamState:
    """The pipelined windows of :class:`StreamState` in float32, for streaming ``step``.

    Same algorithm (every window from the zero state, advanced together); two changes make a
    sample cost about a third: float32 weights (half the bytes through the cache, and float32
    SIMD ``tanh``), and preallocated buffers and views (no temporaries). Raw SI readings go in;
    they are normalized in float64 first (folding the normalization into float32 weights would
    cancel catastrophically on a channel with a large mean and a small spread). Rounding
    differs from the float64 path by about 1e-6 relative;
    :class:`estimators.lstm.estimator.LSTMEstimator` states the tolerance in its tags.

    Parameters
    ----------
    net : NumpyLSTM
    mean, std : ndarray, shape (C,)
        The normalization [SI units of each channel].
    seq_len : int
        Window length [samples].
    """

    def __init__(self, net: NumpyLSTM, mean: np.ndarray, std: np.ndarray, seq_len: int) -> None:
        f32 = np.float32
        hs = net.hidden_size
        self.mean = np.array(mean, dtype=np.float64)
        self.inv_std = 1.0 / np.asarray(std, dtype=np.float64)
        self.w_in = np.ascontiguousarray(net.w_ih_t, dtype=f32)  # (C, 4H)
        self.b_in = net.bias.astype(f32)
        self.w_hh = np.ascontiguousarray(net.w_hh_t, dtype=f32)  # (H, 4H)
        self.dense_t = np.ascontiguousarray(net.dense_t, dtype=f32)  # (H, D)
        self.dense_b = net.dense_b.astype(f32)
        self.out_w = net.out_w.astype(f32)
        self.out_b = f32(net.out_b)
        self.hidden_size = hs
        self.seq_len = seq_len
        self.h = np.zeros((seq_len, hs), f32)  # row j: the window that has consumed j samples
        self.c = np.zeros((seq_len, hs), f32)
        self._xn = np.zeros(len(self.mean))  # float64
        self._x = np.zeros(len(self.mean), f32)
        self._xp = np.empty(4 * hs, f32)
        self._c_new = np.empty((seq_len, hs), f32)
        self._tmp = np.empty((seq_len, hs), f32)
        self._dense = np.empty(self.dense_t.shape[1], f32)
        self._a = np.empty((seq_len, 4 * hs), f32)
        self._make_views()
        self.started = False

    _VIEWS = ("_a_rest", "_sig", "_gate_i", "_gate_f", "_gate_o", "_gate_g", "_h_rest",
              "_c_rest", "_h_last", "_tmp_head", "_c_new_head")

    def _make_views(self) -> None:
        # Views into the buffers, made once (a slice costs as much as a small operation).
        hs, a = self.hidden_size, self._a
        self._a_rest = a[1:]
        self._sig = a[:, :3 * hs]
        self._gate_i, self._gate_f = a[:, :hs], a[:, hs:2 * hs]
        self._gate_o, self._gate_g = a[:, 2 * hs:3 * hs], a[:, 3 * hs:]
        self._h_rest, self._c_rest = self.h[1:], self.c[1:]
        self._h_last = self._tmp[-1]
        self._tmp_head, self._c_new_head = self._tmp[:-1], self._c_new[:-1]

    def __getstate__(self) -> dict:
        # A pickled view would come back as a copy, detached from its buffer: rebuild them.
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_views()

    def set_state(self, h: np.ndarray, c: np.ndarray) -> None:
        """Take over the windows in flight (rows as :attr:`h`, :attr:`c`; any float dtype)."""
        self.h[:] = h
        self.c[:] = c
        self.started = True

    def push(self, x: np.ndarray) -> float:
        """Advance every window in flight by one sample of raw readings ``x`` (C,) [SI] (held
        values where there is no measurement); return vy [m/s] of the window ending with it."""
        xp, a, sig = self._xp, self._a, self._sig
        np.subtract(x, self.mean, out=self._xn)
        self._xn *= self.inv_std
        self._x[:] = self._xn
        np.dot(self._x, self.w_in, out=xp)
        xp += self.b_in
        if not self.started:
            self._prime(xp)
        # Row 0 is the zero state of the window that starts now: its pre-activation is xp.
        np.dot(self._h_rest, self.w_hh, out=self._a_rest)
        self._a_rest += xp
        a[0] = xp
        np.tanh(a, out=a)
        sig *= 0.5
        sig += 0.5
        c_new, tmp = self._c_new, self._tmp
        np.multiply(self._gate_i, self._gate_g, out=c_new)
        np.multiply(self._gate_f, self.c, out=tmp)  # row 0 of c is 0: adds exact zeros
        c_new += tmp
        np.tanh(c_new, out=tmp)
        tmp *= self._gate_o  # h_new
        dense = self._dense
        np.dot(self._h_last, self.dense_t, out=dense)
        dense += self.dense_b
        np.maximum(dense, 0.0, out=dense)
        vy = float(np.dot(dense, self.out_w)) + float(self.out_b)
        # The window that consumed j + 1 samples moves to row j + 1; the finished one leaves.
        self._h_rest[:] = self._tmp_head
        self._c_rest[:] = self._c_new_head
        return vy

    def _prime(self, xp: np.ndarray) -> None:
        # As StreamState.prime: windows before the first are padded with the first sample.
        hs = self.hidden_size
        h = np.zeros(hs, np.float32)
        c = np.zeros(hs, np.float32)
        for j in range(1, self.seq_len):
            a = np.tanh(xp + h @ self.w_hh)
            sig = 0.5 + 0.5 * a[:3 * hs]
            c = sig[:hs] * a[3 * hs:] + sig[hs:2 * hs] * c
            h = sig[2 * hs:] * np.tanh(c)
            self.h[j], self.c[j] = h, c
        self.started = True
