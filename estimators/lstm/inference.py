"""The trained network in NumPy: the float64 reference, and the float32 paths that run it.

Streaming a 12 x 5 window through eager PyTorch costs about 150 us a sample on this CPU. Here:

- each sample's input projection ``W_ih x + b`` is computed once (the windows overlap);
- *pipelined windows* (:class:`StreamState`, :class:`Float32StreamState`): the ``seq_len``
  windows a new sample belongs to are advanced together by one LSTM step each, so a step is one
  small matrix-matrix product instead of ``seq_len - 1`` dependent matrix-vector products, and
  the window ending now comes out complete. Every window still starts from the zero state (the
  reference's windowed network, not a stateful one);
- *blocked windows* (:class:`Float32Windows`, ``Estimator.run``): every window of a block of
  samples advanced together, ``seq_len`` float32 matrix products of (block, H) x (H, 4H) per
  block, in preallocated buffers sized to stay in the core's cache.

:class:`NumpyLSTM` is the float64 reference of all three (equal to PyTorch to rounding); the
float32 paths differ from it by float32 rounding, about 1e-6 relative.

Sigmoid is evaluated as ``0.5 + 0.5 tanh(x / 2)``: the rows of the sigmoid gates are pre-scaled
by 1/2 and reordered to (input, forget, output, cell), so one ``tanh`` over all 4H
pre-activations gives every gate (exact in real arithmetic; ``tanh`` never overflows the way
``exp`` can).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from estimators.lstm.network_names import WEIGHT_NAMES

#: Multiply-adds per BLAS call up to which OpenBLAS (NumPy's BLAS) stays on one thread
#: (``SMP_THRESHOLD_MIN x GEMM_MULTITHREAD_THRESHOLD`` = 65536 x 4 in its ``interface/gemm.c``).
_ONE_THREAD_MNK = 65536 * 4


def matmul_one_thread(x: np.ndarray, w: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out[:] = x @ w`` for ``x`` (m, k), ``w`` (k, n) or (k,), as BLAS calls that each stay
    on one thread.

    Why: on a shared or busy machine a multi-threaded BLAS call waits for its slowest thread;
    measured on the 2-core development machine under load, a (2048, 128) x (128, 512) float32
    product took 3x longer on OpenBLAS's default two threads than on one. Parallelism belongs
    to the caller (the study runs records in worker processes). The rows are cut into groups
    small enough for OpenBLAS's single-thread path and handed to one stacked ``matmul`` (one
    BLAS call per group from C, no Python loop); each row's arithmetic is the same as in one
    big product. ``x`` and ``out`` must be C-contiguous.
    """
    m, k = x.shape
    n = w.shape[1] if w.ndim == 2 else 1
    rows = max(1, _ONE_THREAD_MNK // (k * n))
    full = m // rows * rows
    if full:
        tail_shape = (n,) if w.ndim == 2 else ()
        np.matmul(x[:full].reshape(-1, rows, k), w,
                  out=out[:full].reshape(-1, rows, *tail_shape))
    if full < m:
        np.matmul(x[full:], w, out=out[full:])
    return out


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


@dataclass(frozen=True)
class Float32Weights:
    """A :class:`NumpyLSTM`'s weights in float32 (layout of :class:`NumpyLSTM`: gates
    reordered, sigmoid rows scaled by 1/2) and the input normalization, kept in float64.

    Raw SI readings are normalized in float64 and only then rounded to float32: folding the
    normalization into float32 weights would cancel catastrophically on a channel with a large
    mean and a small spread.
    """

    mean: np.ndarray  # (C,) float64 [SI unit of each channel]
    inv_std: np.ndarray  # (C,) float64 [1 / SI unit]
    w_in: np.ndarray  # (C, 4H) float32
    b_in: np.ndarray  # (4H,)
    w_hh: np.ndarray  # (H, 4H)
    dense_t: np.ndarray  # (H, D)
    dense_b: np.ndarray  # (D,)
    out_w: np.ndarray  # (D,)
    out_b: float  # the float32-rounded output bias, as a Python float
    hidden_size: int

    @classmethod
    def of(cls, net: NumpyLSTM, mean: np.ndarray, std: np.ndarray) -> Float32Weights:
        """The float32 copy of ``net`` with the normalization ``mean``, ``std`` (C,) [SI]."""
        f32 = np.float32
        return cls(
            mean=np.array(mean, dtype=np.float64),
            inv_std=1.0 / np.asarray(std, dtype=np.float64),
            w_in=np.ascontiguousarray(net.w_ih_t, dtype=f32),
            b_in=net.bias.astype(f32),
            w_hh=np.ascontiguousarray(net.w_hh_t, dtype=f32),
            dense_t=np.ascontiguousarray(net.dense_t, dtype=f32),
            dense_b=net.dense_b.astype(f32),
            out_w=net.out_w.astype(f32),
            out_b=float(f32(net.out_b)),
            hidden_size=net.hidden_size,
        )

    def cell(self, xp: np.ndarray, h: np.ndarray, c: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
        """One float32 LSTM step (allocating; for the few steps that fill a pipeline):
        projected input ``xp`` (..., 4H), state ``h``, ``c`` (..., H) -> new ``h``, ``c``."""
        hs = self.hidden_size
        a = np.tanh(xp + h @ self.w_hh)
        sig = 0.5 + 0.5 * a[..., :3 * hs]
        c_new = sig[..., :hs] * a[..., 3 * hs:] + sig[..., hs:2 * hs] * c
        return sig[..., 2 * hs:] * np.tanh(c_new), c_new


class Float32StreamState:
    """The pipelined windows of :class:`StreamState` in float32, for streaming ``step``.

    Same algorithm (every window from the zero state, advanced together); two changes make a
    sample cost about a third: float32 weights (half the bytes through the cache, and float32
    SIMD ``tanh``), and preallocated buffers and views (no temporaries). Raw SI readings go in
    (normalized in float64 first, see :class:`Float32Weights`). Rounding differs from the
    float64 path by about 1e-6 relative; :class:`estimators.lstm.estimator.LSTMEstimator`
    states the tolerance in its tags.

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
        self.weights = wts = Float32Weights.of(net, mean, std)
        # Bound once: push() is the hot path, an attribute lookup fewer per weight.
        self.mean, self.inv_std = wts.mean, wts.inv_std
        self.w_in, self.b_in, self.w_hh = wts.w_in, wts.b_in, wts.w_hh
        self.dense_t, self.dense_b = wts.dense_t, wts.dense_b
        self.out_w, self.out_b = wts.out_w, wts.out_b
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

    def resume(self, tail: np.ndarray) -> None:
        """Take over a stream from the projected inputs of its last ``seq_len - 1`` samples
        (``tail`` (seq_len - 1, 4H) float32, oldest first, e.g. :attr:`Float32Windows.tail`):
        row ``j`` becomes the window that has consumed the last ``j`` of them."""
        hs, n_tail = self.hidden_size, self.seq_len - 1
        if tail.shape != (n_tail, 4 * hs):
            raise ValueError(f"tail must have shape {(n_tail, 4 * hs)}, got {tail.shape}")
        self.h[0] = 0.0
        self.c[0] = 0.0
        for j in range(1, self.seq_len):
            h = c = np.zeros(hs, np.float32)
            for row in tail[n_tail - j:]:
                h, c = self.weights.cell(row, h, c)
            self.h[j], self.c[j] = h, c
        self.started = True

    def push(self, x: np.ndarray) -> float:
        """Advance every window in flight by one sample of raw readings ``x`` (C,) [SI] (held
        values where there is no measurement); return vy [m/s] of the window ending with it."""
        xp, a, sig = self._xp, self._a, self._sig
        np.subtract(x, self.mean, out=self._xn)
        # Normalized in float64, rounded to float32 on the way out (one call fewer).
        np.multiply(self._xn, self.inv_std, out=self._x, casting="same_kind")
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
        vy = float(np.dot(dense, self.out_w)) + self.out_b
        # The window that consumed j + 1 samples moves to row j + 1; the finished one leaves.
        self._h_rest[:] = self._tmp_head
        self._c_rest[:] = self._c_new_head
        return vy

    def _prime(self, xp: np.ndarray) -> None:
        # As StreamState.prime: windows before the first are padded with the first sample.
        h = c = np.zeros(self.hidden_size, np.float32)
        for j in range(1, self.seq_len):
            h, c = self.weights.cell(xp, h, c)
            self.h[j], self.c[j] = h, c
        self.started = True


class Float32Windows:
    """Every window of a stream in float32, a block of samples at a time (``Estimator.run``).

    The arithmetic of :class:`Float32StreamState` batched the other way: instead of the
    ``seq_len`` windows a sample belongs to, the windows ending at each of up to ``block``
    samples are advanced together, ``seq_len`` steps of one (block, H) x (H, 4H) float32
    matrix product each. Each sample is normalized and projected once (the windows overlap);
    the last ``seq_len - 1`` projected samples carry over to the next block, so a stream may
    be pushed in pieces of any length with the same result. Memory is the preallocated
    buffers, ``(block x (11 H + D + C + 1) + 4 H (seq_len - 1)) x 4`` bytes whatever the
    stream's length (:meth:`buffer_bytes`; 6.1 MB for block 1024, H = 128, D = 64, C = 12).

    Parameters
    ----------
    net : NumpyLSTM
    mean, std : ndarray, shape (C,)
        The normalization [SI units of each channel].
    seq_len : int
        Window length [samples].
    block : int
        Windows evaluated together [samples]; the buffers are sized by it.
    """

    def __init__(self, net: NumpyLSTM, mean: np.ndarray, std: np.ndarray, seq_len: int,
                 block: int = 1024) -> None:
        if not (isinstance(block, int) and block >= 1):
            raise ValueError(f"block must be an int >= 1 [samples], got {block!r}")
        f32 = np.float32
        self.weights = wts = Float32Weights.of(net, mean, std)
        hs = wts.hidden_size
        self.hidden_size, self.seq_len, self.block = hs, seq_len, block
        # Rows 0 .. seq_len - 2: the projected tail of the previous block; then this block's.
        self._xp = np.empty((seq_len - 1 + block, 4 * hs), f32)
        self._a = np.empty((block, 4 * hs), f32)
        self._h = np.empty((block, hs), f32)
        self._c = np.empty((block, hs), f32)
        self._tmp = np.empty((block, hs), f32)
        self._dense = np.empty((block, wts.dense_t.shape[1]), f32)
        self._x = np.empty((block, len(wts.mean)), f32)
        self._vy = np.empty(block, f32)
        self.started = False

    def buffer_bytes(self) -> int:
        """Bytes of the preallocated buffers (the memory of a pass beyond its input/output)."""
        return sum(b.nbytes for b in (self._xp, self._a, self._h, self._c, self._tmp,
                                      self._dense, self._x, self._vy))

    @property
    def tail(self) -> np.ndarray:
        """Projected inputs (seq_len - 1, 4H) float32 of the last ``seq_len - 1`` samples pushed,
        oldest first (padded with the first sample while fewer were pushed)."""
        if not self.started:
            raise ValueError("Float32Windows.tail: no sample pushed yet")
        return self._xp[:self.seq_len - 1].copy()

    def push(self, raw: np.ndarray) -> np.ndarray:
        """vy [m/s] (m,) float64 of the windows ending at each row of ``raw`` (m, C) [SI]
        (held readings: no NaN), continuing the samples pushed before."""
        raw = np.asarray(raw, dtype=np.float64)
        if raw.ndim != 2 or raw.shape[1] != len(self.weights.mean):
            raise ValueError(f"raw must have shape (m, {len(self.weights.mean)}), "
                             f"got {raw.shape}")
        out = np.empty(len(raw))
        for s in range(0, len(raw), self.block):
            self._push_block(raw[s:s + self.block], out[s:s + self.block])
        return out

    def _push_block(self, raw: np.ndarray, out: np.ndarray) -> None:
        w, hs, b, n_tail = self.weights, self.hidden_size, len(raw), self.seq_len - 1
        xp = self._xp
        x = self._x[:b]
        x[:] = (raw - w.mean) * w.inv_std  # normalized in float64, then rounded
        matmul_one_thread(x, w.w_in, xp[n_tail:n_tail + b])
        xp[n_tail:n_tail + b] += w.b_in
        if not self.started:  # before the window is full: pad with the first sample
            xp[:n_tail] = xp[n_tail]
            self.started = True
        a, h, c, tmp = self._a[:b], self._h[:b], self._c[:b], self._tmp[:b]
        sig, gate_o = a[:, :3 * hs], a[:, 2 * hs:3 * hs]
        gate_i, gate_f, gate_g = a[:, :hs], a[:, hs:2 * hs], a[:, 3 * hs:]
        for k in range(self.seq_len):
            # Step k of the window ending at block sample i reads projected row i + k.
            if k == 0:  # zero state: no recurrent product, no forget term
                np.tanh(xp[:b], out=a)
            else:
                matmul_one_thread(h, w.w_hh, a)
                a += xp[k:k + b]
                np.tanh(a, out=a)
            sig *= 0.5
            sig += 0.5
            if k == 0:
                np.multiply(gate_i, gate_g, out=c)
            else:
                np.multiply(gate_f, c, out=c)
                np.multiply(gate_i, gate_g, out=tmp)
                c += tmp
            np.tanh(c, out=h)
            h *= gate_o
        dense = self._dense[:b]
        matmul_one_thread(h, w.dense_t, dense)
        dense += w.dense_b
        np.maximum(dense, 0.0, out=dense)
        vy = self._vy[:b]
        matmul_one_thread(dense, w.out_w, vy)
        out[:] = vy
        out += w.out_b
        # The last seq_len - 1 projected samples start the next block (a copy: the two
        # ranges overlap when the block is shorter than the tail).
        xp[:n_tail] = xp[b:b + n_tail].copy()
