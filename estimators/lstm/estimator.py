"""The LSTM estimators behind the :class:`~estimators.base.Estimator` interface (NumPy only).

Registered names: ``lstm`` (:class:`LSTMEstimator`, the reference 12-channel network and its
shipped checkpoint) and ``lstm5`` (:class:`LSTM5Estimator`, the same network on the five
channels of :data:`vehicle.channels.BASIC_NAMES`). Running a checkpoint needs NumPy and
safetensors only; :meth:`LSTMEstimator.fit` (training a new network) needs torch.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from estimators.base import Estimator, NotResetError, Tags, validate_stream
from estimators.lstm.checkpoint import Checkpoint, checkpoint_paths, load_checkpoint, read_metadata
from estimators.lstm.config import TrainConfig, resolve_channels
from estimators.lstm.inference import Float32StreamState, Float32Windows, NumpyLSTM
from estimators.validation import (
    AnyOf,
    Boolean,
    FileParameter,
    InstanceOf,
    Interval,
    Nullable,
    SequenceOf,
)
from vehicle.channels import BASIC_NAMES, SENSOR_NAMES

#: ``run`` processes a stream in chunks of this many samples (the windowed mode evaluates the
#: chunk's windows together, :class:`~estimators.lstm.inference.Float32Windows`): beyond the
#: stream's own arrays and the output, memory is bounded by the chunk's buffers (6.1 MB for
#: H = 128), whatever the stream's length. At 1024 the (chunk, 4H) float32 work array (2 MB)
#: fits the core's L2 cache; 512 to 2048 run within 12 % of each other, 8192 12-24 % slower
#: than the best (``benchmarks/bench_lstm.py --streaming-only --chunks 512,1024,2048,8192``).
_CHUNK = 1024
#: ``run`` (float32 blocked windows) against the ``step`` loop (float32 pipelined windows) and
#: against the float64 reference :class:`~estimators.lstm.inference.NumpyLSTM` [m/s]: the
#: stated tolerance of the conformance check. Measured differences are below 3e-7 m/s on the
#: shipped networks (``benchmarks/bench_lstm.py`` prints them); the two float32 paths differ
#: only in the order of float32 rounding (matrix product shapes).
RUN_STEP_ATOL_M_S = 1e-4


@dataclass(frozen=True)
class _Model:
    """A loaded network with its input normalization (shared, never mutated)."""

    net: NumpyLSTM
    mean: np.ndarray  # per channel, SI unit
    std: np.ndarray
    channels: tuple[str, ...]
    seq_len: int
    hidden_size: int
    metadata: dict


def _model_from(ckpt_weights: dict, metadata: dict) -> _Model:
    ckpt = Checkpoint(weights=ckpt_weights, metadata=metadata, path=Path("."))
    norm = ckpt.normalization
    return _Model(NumpyLSTM(ckpt.weights), norm.mean, norm.std, ckpt.channels, ckpt.seq_len,
                  ckpt.hidden_size, metadata)


@functools.lru_cache(maxsize=16)
def _load_cached(path: str, mtime_ns: int, size: int) -> _Model:
    ckpt = load_checkpoint(path)
    return _model_from(ckpt.weights, ckpt.metadata)


def _load_model(ref: str | os.PathLike) -> _Model:
    weights_path, meta_path = checkpoint_paths(ref)
    try:
        st = weights_path.stat()
        key = (st.st_mtime_ns ^ meta_path.stat().st_mtime_ns, st.st_size)
    except FileNotFoundError:
        key = (0, 0)  # load_checkpoint raises the clear error
    return _load_cached(str(weights_path), *key)


@functools.lru_cache(maxsize=16)
def _checkpoint_channels(ref: str) -> tuple[str, ...]:
    return tuple(read_metadata(ref)["channels"])


class LSTMEstimator(Estimator):
    """Windowed LSTM (reference Table 2): the last ``seq_len`` samples -> vy [m/s].

    Parameters
    ----------
    checkpoint : str or path-like or None
        A shipped checkpoint name (``"lstm"``, ``"lstm5"``), or the path of a checkpoint
        written by ``study train`` (``NAME``, ``NAME.safetensors`` or ``NAME.json``). ``None``:
        no weights until :meth:`fit`.
    channels : str or tuple of str or None
        Input channels (a set name, ``reference`` or ``basic``, or channel names). ``None``:
        the checkpoint's. With a checkpoint, a value that differs from its channels is an error;
        for :meth:`fit` it chooses the inputs (default: all 12).
    seq_len : int or None
        Window length [samples at 200 Hz]; as ``channels``: checked against a checkpoint, used by
        :meth:`fit` (default 5).
    hidden_size : int or None
        LSTM units; as ``seq_len`` (default 128).
    stateful : bool
        ``False`` (the reference): every output comes from a fresh zero state run over the last
        ``seq_len`` samples. ``True``: the hidden state is carried along the whole stream and
        updated with each sample (one LSTM step per sample). A network trained on windows was
        never trained for horizons beyond ``seq_len``, so this mode is an experiment, not the
        reference.
    max_sideslip_deg : float or None
        Plausibility bound on the output: ``|vy| <= tan(max_sideslip_deg) |vx|`` with ``vx`` the
        ESP's longitudinal speed [m/s] (when ``vx`` is an input). The J-turn training grid never
        exceeds 13 deg, so the default 30 deg only cuts outputs a car cannot have (and gives
        vy = 0 at standstill, where the network has never seen data). ``None``: raw network.
    max_epochs : int
        Cap on the early-stopping phase of :meth:`fit` [epochs].
    seed : int
        Seed of :meth:`fit`.

    Notes
    -----
    *Before the window is full* (the first ``seq_len - 1`` samples of a stream) the window is
    left-padded with copies of the stream's first sample, as if the car had held that state;
    so there is an output from the very first sample on, and it is a steady-state estimate.

    *No measurement*: a missing, NaN or infinite channel holds its last valid value; before the
    first valid value it is the training mean of that channel (normalized input 0).

    The network assumes 200 Hz samples (the data contract); time stamps are checked for order
    but not used otherwise. Inference is NumPy (:mod:`estimators.lstm.inference`), float32 in
    the windowed mode: ``run`` evaluates the windows of a chunk of samples together
    (:class:`~estimators.lstm.inference.Float32Windows`, memory bounded by the chunk), the
    ``step`` advances the windows a sample belongs to together
    (:class:`~estimators.lstm.inference.Float32StreamState`). Both equal the float64 reference
    network, and each other, within :data:`RUN_STEP_ATOL_M_S` (stated in the tags; the
    conformance check uses it). The stateful mode is float64 in both.
    """

    outputs = ("vy",)
    tags = Tags(needs_fit=False, run_matches_step_atol=RUN_STEP_ATOL_M_S,
                run_matches_step_rtol=0.0)
    _parameter_constraints = {
        "checkpoint": Nullable(FileParameter("checkpoint", files=checkpoint_paths)),
        # A set name or comma list (str) or channel names; resolve_channels checks the names.
        "channels": Nullable(AnyOf(InstanceOf(str), SequenceOf(InstanceOf(str)))),
        # Bounded by what a window network of a car's signals can use: 4,000 samples are 20 s
        # at 200 Hz (the reference study's window is 5); 1,024 units are 8x its LSTM and
        # already 4 M weights. Beyond, a slip of units or digits, and hours of training.
        "seq_len": Nullable(Interval(1, 4000, type=int)),
        "hidden_size": Nullable(Interval(1, 1024, type=int)),
        "stateful": Boolean(),
        "max_sideslip_deg": Nullable(Interval(0, 90, closed="neither")),
        "max_epochs": Interval(1, 10_000, type=int),
        "seed": Interval(0, 2**32 - 1, type=int),  # NumPy's legacy and torch's seed range
    }

    def __init__(
        self,
        checkpoint: str | os.PathLike | None = "lstm",
        channels: str | tuple[str, ...] | None = None,
        seq_len: int | None = None,
        hidden_size: int | None = None,
        stateful: bool = False,
        max_sideslip_deg: float | None = 30.0,
        max_epochs: int = 100,
        seed: int = 0,
    ) -> None:
        self.checkpoint = checkpoint
        self.channels = channels
        self.seq_len = seq_len
        self.hidden_size = hidden_size
        self.stateful = stateful
        self.max_sideslip_deg = max_sideslip_deg
        self.max_epochs = max_epochs
        self.seed = seed

    # --- declarations ---------------------------------------------------------------------
    @property
    def required_channels(self) -> tuple[str, ...]:  # type: ignore[override]
        """Input channels: the fitted model's, else ``channels``, else the checkpoint's."""
        model = self.__dict__.get("model_")
        if model is not None:
            return model.channels
        if self.channels is not None:
            return resolve_channels(self.channels)
        if self.checkpoint is None:
            return self._default_channels()
        return _checkpoint_channels(str(self.checkpoint))

    def _default_channels(self) -> tuple[str, ...]:
        """Inputs of :meth:`fit` when ``channels`` is ``None``."""
        return SENSOR_NAMES

    # --- model ----------------------------------------------------------------------------
    def _check_variant(self, model: _Model) -> None:
        wanted = {
            "channels": None if self.channels is None else resolve_channels(self.channels),
            "seq_len": self.seq_len, "hidden_size": self.hidden_size,
        }
        have = {"channels": model.channels, "seq_len": model.seq_len,
                "hidden_size": model.hidden_size}
        bad = {k: (v, have[k]) for k, v in wanted.items() if v is not None and v != have[k]}
        if bad:
            raise ValueError(
                f"checkpoint {self.checkpoint!s} does not match the requested variant: "
                + "; ".join(f"{k} {want!r} requested, checkpoint has {got!r}"
                            for k, (want, got) in bad.items())
                + " (train one with `study train` or fit())"
            )

    def _model(self) -> _Model:
        model = self.__dict__.get("model_")
        if model is None:
            if self.checkpoint is None:
                raise NotResetError(f"{type(self).__name__}(checkpoint=None): call fit() first")
            model = _load_model(self.checkpoint)
            self._check_variant(model)
            self.model_ = model
        return model

    def info(self) -> dict[str, Any]:
        """Provenance of the loaded network: parameter count, weights hash, the hash of the
        dataset it was trained on, split, epochs, losses (read by the study runner)."""
        m = self._model().metadata
        return {"parameter_count": m.get("parameter_count"),
                "checkpoint": str(self.checkpoint),
                "weights_sha256": m.get("weights_sha256"),
                "integrity_sha256": m.get("integrity_sha256"),
                "package_version": m.get("package_version"),
                "training_dataset_hash": m.get("dataset", {}).get("hash"),
                "split": m.get("split", {}).get("kind"), "epochs": m.get("epochs"),
                "losses": m.get("losses"), "test_rmse_m_s": m.get("test_rmse_m_s"),
                "channels": list(m.get("channels", [])), "seq_len": m.get("seq_len")}

    def parameter_count(self) -> int | None:
        """Learned parameters of the loaded network (one bias vector per gate, as MATLAB)."""
        count = self._model().metadata.get("parameter_count")
        return int(count) if isinstance(count, int) else None

    def fit(self, streams: Iterable[pd.DataFrame],
            truths: Iterable[pd.DataFrame] | None = None) -> LSTMEstimator:
        """Train a new network on the streams (the reference protocol; needs torch).

        Parameters
        ----------
        streams : iterable of DataFrame
            Sensor streams, one per run, 200 Hz.
        truths : iterable of DataFrame
            Matching truth tables (``true_vy`` [m/s] is the target).
        """
        from estimators.lstm.train import train  # torch: an optional dependency

        self.validate_params()
        if truths is None:
            raise ValueError("fit needs truths (true_vy is the target)")
        frames = []
        for k, (s, tr) in enumerate(zip(streams, truths, strict=True)):
            f = s.drop(columns=[c for c in ("run_id",) if c in s.columns]).copy()
            f["true_vy"] = tr["true_vy"].to_numpy()
            f["run_id"] = k
            frames.append(f)
        samples = pd.concat(frames, ignore_index=True)
        config = TrainConfig(
            channels=self.channels if self.channels is not None else self._default_channels(),
            seq_len=self.seq_len or 5, hidden_size=self.hidden_size or 128,
            max_epochs=self.max_epochs, seed=self.seed)
        digest = str(pd.util.hash_pandas_object(samples, index=False).sum())
        result = train(samples, config, dataset_hash=digest, device="cpu")
        self.model_ = _model_from(result.weights, result.metadata)
        return self

    # --- streaming ------------------------------------------------------------------------
    def _reset(self) -> None:
        model = self._model()
        # Last valid raw readings [SI]; before the first, the training mean (normalized 0).
        self.held_ = model.mean.copy()
        self.windows_ = None if self.stateful else Float32StreamState(
            model.net, model.mean, model.std, model.seq_len)  # windows in flight
        self.count_ = 0
        self.h_: np.ndarray | None = None
        self.c_: np.ndarray | None = None
        # The sideslip bound, prepared once: |vy| <= tan_max_ |held[vx_index_]|.
        bounded = self.max_sideslip_deg is not None and "vx" in model.channels
        self.vx_index_ = model.channels.index("vx") if bounded else -1
        self.tan_max_ = math.tan(math.radians(self.max_sideslip_deg)) if bounded else math.inf

    def _limit(self, model: _Model, held: np.ndarray) -> float | np.ndarray:
        """Bound on |vy| [m/s] from the raw (held) readings, ``inf`` without one."""
        if self.max_sideslip_deg is None or "vx" not in model.channels:
            return math.inf
        vx = held[..., model.channels.index("vx")]
        return np.abs(vx) * math.tan(math.radians(self.max_sideslip_deg))

    def _step(self, t: float, dt: float, z: tuple[float, ...]) -> tuple[float, ...]:
        model = self.model_
        held = self.held_
        for i, v in enumerate(z):
            if v == v:  # not NaN: a measurement
                held[i] = v
        if self.stateful:
            xp = model.net.project(((held - model.mean) / model.std)[None])
            self.h_, self.c_ = model.net.cell(xp, self.h_, self.c_)
            vy = float(model.net.head(self.h_)[0])
        else:
            vy = self.windows_.push(held)
        self.count_ += 1
        if self.vx_index_ < 0:
            return (vy,)
        lim = self.tan_max_ * abs(float(held[self.vx_index_]))
        return (min(max(vy, -lim), lim),)

    def run(self, stream: pd.DataFrame) -> pd.DataFrame:
        """Reset, then estimate over a whole stream, batched; equal to the ``step`` loop.

        See :meth:`estimators.base.Estimator.run` for the contract; the state afterwards is the
        one the ``step`` loop would leave (so ``step`` may continue the stream). The stream is
        processed in chunks of :data:`_CHUNK` samples, so memory beyond the stream's arrays and
        the output does not grow with its length.
        """
        self.validate_params()  # before required_channels, which reads the checkpoint
        t, z = validate_stream(stream, self.required_channels)
        self.reset()
        model = self.model_
        net = model.net
        n, length = len(t), model.seq_len
        vy = np.empty(n)
        held = self.held_
        h = c = None
        # Windowed: the chunk's windows together, float32; the tail of projected samples
        # carries over between chunks (before the first is full: padded with the first sample).
        windows = None if self.stateful else Float32Windows(
            net, model.mean, model.std, length, block=min(_CHUNK, n))
        for a in range(0, n, _CHUNK):
            b = min(a + _CHUNK, n)
            raw = _hold_last_valid(z[a:b], held)
            held = raw[-1].copy()
            if windows is not None:
                out = windows.push(raw)
            else:
                xp = net.project((raw - model.mean) / model.std)
                hs = np.empty((b - a, model.hidden_size))
                for k in range(b - a):
                    h, c = net.cell(xp[k:k + 1], h, c)
                    hs[k] = h[0]
                out = net.head(hs)
            lim = self._limit(model, raw)
            vy[a:b] = np.clip(out, -lim, lim)
        self.held_ = held
        self.h_, self.c_ = h, c
        if windows is not None:
            # The windows in flight after the last sample, so step() may continue after run().
            self.windows_.resume(windows.tail)
        self.count_ = n
        self.t_prev_ = float(t[-1])
        frame = pd.DataFrame({"vy": vy})
        frame.insert(0, "t", t)
        return frame


def _hold_last_valid(x: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``x`` (m, C) with every NaN replaced by the last valid value above it, or by ``start``
    (C,) before the first (a forward fill that continues across chunks)."""
    m, n_ch = x.shape
    rows = np.where(np.isnan(x), 0, np.arange(1, m + 1)[:, None])
    np.maximum.accumulate(rows, axis=0, out=rows)
    return np.concatenate([start[None], x])[rows, np.arange(n_ch)]


class LSTM5Estimator(LSTMEstimator):
    """The reference network on the five channels every vehicle log has
    (:data:`vehicle.channels.BASIC_NAMES`: steering-wheel angle, ax, ay, yaw rate, vx).

    Same parameters as :class:`LSTMEstimator`; the default checkpoint is the shipped ``lstm5``
    and :meth:`fit` defaults to the five channels.
    """

    def __init__(
        self,
        checkpoint: str | os.PathLike | None = "lstm5",
        channels: str | tuple[str, ...] | None = None,
        seq_len: int | None = None,
        hidden_size: int | None = None,
        stateful: bool = False,
        max_sideslip_deg: float | None = 30.0,
        max_epochs: int = 100,
        seed: int = 0,
    ) -> None:
        super().__init__(checkpoint, channels, seq_len, hidden_size, stateful, max_sideslip_deg,
                         max_epochs, seed)


    def _default_channels(self) -> tuple[str, ...]:
        return BASIC_NAMES
