"""Learned window estimators behind the :class:`~estimators.base.Estimator` interface.

Registered names and their shipped checkpoints (``estimators/learned/data``): ``hybrid`` (a
feed-forward network that corrects the Luenberger observer's vy), ``ffn`` (feed-forward on
delayed inputs), ``gru``, ``tcn``, ``tdnn`` where shipped; see ``data/README.md`` for how each
was trained. Running a checkpoint needs NumPy and safetensors only.

Every estimator here outputs ``vy`` [m/s] and ``vy_var`` [m^2/s^2], the variance the network's
log-variance head predicts for its estimate (trained by Gaussian likelihood on held-out runs'
residuals' scale), so NEES applies to it as to the filters.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from estimators.base import Estimator, Tags, validate_stream
from estimators.learned.checkpoint import LearnedCheckpoint, load, paths
from estimators.learned.features import PHYSICS_OUTPUTS, FeatureSpec, feature_rows
from estimators.learned.networks import NumpyNet
from estimators.lstm.windows import Normalization
from estimators.registry import make
from estimators.validation import FileParameter

#: ``run`` evaluates this many windows at a time (bounds memory on long logs).
_CHUNK = 16384
#: Bound on the normalized log-variance before exponentiation (exp(30) ~ 1e13: never reached
#: by a trained head; keeps a wild input from giving inf).
_LOG_VAR_LIMIT = 30.0


@dataclass(frozen=True)
class _Model:
    nets: tuple[NumpyNet, ...]  # ensemble members (one for a single network)
    features: FeatureSpec
    mean: np.ndarray
    std: np.ndarray
    parity: np.ndarray
    scale: float
    tap_rows: np.ndarray  # row of each tap in a (history + 1)-row buffer, oldest first
    metadata: dict
    fill: np.ndarray  # per channel [SI]: the reading assumed before the first valid one


def _model_from(ckpt: LearnedCheckpoint) -> _Model:
    return make_model([NumpyNet(ckpt.arch, w) for w in ckpt.weights], ckpt.features,
                      ckpt.normalization, ckpt.target_scale_m_s, ckpt.metadata)


def make_model(nets: NumpyNet | list[NumpyNet], features: FeatureSpec, norm: Normalization,
               scale: float, metadata: dict) -> _Model:
    """The inference bundle of a network, its features, normalization and target scale."""
    mean = dict(zip(norm.channels, norm.mean, strict=True))
    # A channel the network does not see directly gets 0 before its first valid reading.
    fill = np.array([mean.get(c, 0.0) for c in features.channels])
    nets = tuple(nets) if isinstance(nets, list | tuple) else (nets,)
    return _Model(nets, features, norm.mean, norm.std, features.parity, scale,
                  features.history - np.asarray(features.taps), metadata, fill)


@functools.lru_cache(maxsize=16)
def _load_cached(ref: str, key: tuple[int, int]) -> _Model:
    return _model_from(load(ref))


def load_model(ref: str | os.PathLike) -> _Model:
    """The loaded, verified checkpoint (cached while its files are unchanged)."""
    w_path, m_path = paths(ref)
    try:
        key = (w_path.stat().st_mtime_ns ^ m_path.stat().st_mtime_ns, w_path.stat().st_size)
    except FileNotFoundError:
        key = (0, 0)  # load() raises the clear error
    return _load_cached(str(ref) if not isinstance(ref, str) else ref, key)


def symmetric_head(model: _Model, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized mean and variance of windows (B, T, F), mirror symmetry built in.

    Per member, ``mean(x) = (g0(x) - g0(P x)) / 2`` is odd and ``logvar(x) = (g1(x) +
    g1(P x)) / 2`` is even under mirroring ``P`` (the parity of each feature), exactly, whatever
    the weights. An ensemble's mean is the members' average and its variance that of their
    equal-weight Gaussian mixture: the mean predicted variance plus the spread of the means.
    """
    b = len(windows)
    pair = np.concatenate([windows, windows * model.parity])
    means, variances = [], []
    for net in model.nets:
        g = net(pair)
        means.append(0.5 * (g[:b, 0] - g[b:, 0]))
        log_var = np.clip(0.5 * (g[:b, 1] + g[b:, 1]), -_LOG_VAR_LIMIT, _LOG_VAR_LIMIT)
        variances.append(np.exp(log_var))
    if len(means) == 1:
        return means[0], variances[0]
    m = np.mean(means, axis=0)
    return m, np.mean(variances, axis=0) + np.mean((np.asarray(means) - m) ** 2, axis=0)


class WindowNetEstimator(Estimator):
    """A window network (feed-forward, TDNN, GRU or TCN) on portable channels, optionally
    correcting a physics estimator's vy (a hybrid).

    Parameters
    ----------
    checkpoint : str or path-like
        A shipped name (``hybrid``, ``ffn``, ...) or a checkpoint written by
        :mod:`estimators.learned.train` (``NAME``, ``NAME.safetensors`` or ``NAME.json``).

    Notes
    -----
    *Window*: the features at the checkpoint's taps (delays in samples at 200 Hz; e.g.
    0, 2, 5, ... 80 = 400 ms of history). Before a stream has that much history the window is
    padded with the stream's first feature row (as if the car had held that state).

    *No measurement*: a missing, NaN or infinite channel holds its last valid value (before the
    first valid one: its training mean), and the derived features are computed from the held
    readings. The physics estimator handles its own missing channels.

    *Output*: ``vy = vy_physics + s m(x)`` and ``vy_var = s^2 exp(l(x))`` with ``m``, ``l`` the
    network's symmetrized mean and log-variance and ``s`` the training residual's scale [m/s]
    (``vy_physics = 0`` without a physics estimator). ``vy_var`` is the network's own predicted
    error variance; it does not include the physics estimator's covariance.

    ``run`` is batched and equals the ``step`` loop to rounding (float64 throughout).
    """

    outputs = ("vy", "vy_var")
    tags = Tags(gives_covariance=True, run_matches_step_atol=1e-10, run_matches_step_rtol=1e-8)
    _parameter_constraints = {"checkpoint": FileParameter("checkpoint", files=paths)}

    def __init__(self, checkpoint: str | os.PathLike = "hybrid") -> None:
        self.checkpoint = checkpoint

    @property
    def required_channels(self) -> tuple[str, ...]:  # type: ignore[override]
        """The checkpoint's input channels."""
        return self._model().features.channels

    def _model(self) -> _Model:
        model = self.__dict__.get("model_")
        if model is None:
            model = load_model(self.checkpoint)
            self.model_ = model
        return model

    def info(self) -> dict[str, Any]:
        """Provenance of the checkpoint (read by the study runner)."""
        m = self._model().metadata
        return {"checkpoint": str(self.checkpoint), "weights_sha256": m.get("weights_sha256"),
                "arch": m.get("arch"), "features": m.get("features"),
                "training_dataset_hash": m.get("dataset", {}).get("hash"),
                "split": m.get("split", {}).get("kind"), "epochs": m.get("epochs"),
                "losses": m.get("losses"), "parameter_count": m.get("parameter_count"),
                "training_sources": [
                    {"hash": src.get("hash"), "n_runs": src.get("n_runs"),
                     "what": (src.get("attrs") or {}).get("data_campaign")
                     or (src.get("attrs") or {}).get("grid") or src.get("path")}
                    for src in m.get("data_sources") or []]}

    def parameter_count(self) -> int | None:
        """Learned parameters of the network (the physics estimator's are not counted)."""
        return int(self._model().metadata["parameter_count"])

    def identity(self) -> dict[str, Any]:
        """Hashes of the checkpoint's files (the declared file) and the physics estimator's own
        identity (a hybrid's output follows the EKF's shipped tuning too), for the study's
        cache key."""
        out = super().identity()
        phys = self._physics(self._model())
        if phys is not None:
            out["physics"] = {"estimator": type(phys).__name__, "params": repr(phys.get_params()),
                              "identity": phys.identity()}
        return out

    def _physics(self, model: _Model) -> Estimator | None:
        if model.features.physics is None:
            return None
        phys = make(model.features.physics, **model.features.physics_params)
        missing = [c for c in phys.required_channels if c not in model.features.channels]
        if missing:
            raise ValueError(f"{type(self).__name__}: physics estimator "
                             f"{model.features.physics!r} needs channels {missing} that the "
                             "checkpoint's features lack")
        return phys

    def _reset(self) -> None:
        model = self._model()
        self.physics_ = self._physics(model)
        if self.physics_ is not None:
            self.physics_.reset()
        # Last valid reading per channel [SI]; before the first, the training mean.
        self.held_ = model.fill.copy()
        self.buffer_: np.ndarray | None = None  # (history + 1, F) normalized, oldest first

    def _outputs(self, model: _Model, windows: np.ndarray, base: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        m, var = symmetric_head(model, windows)
        return base + model.scale * m, model.scale ** 2 * var

    def _step(self, t: float, dt: float, z: tuple[float, ...]) -> tuple[float, ...]:
        model = self.model_
        phys = None
        if self.physics_ is not None:
            sample = dict(zip(model.features.channels, z, strict=True))
            sample["t"] = t
            out = self.physics_.step(sample)
            phys = np.array([[out.get(k, np.nan) for k in PHYSICS_OUTPUTS]])
        zr = np.asarray(z, dtype=np.float64)
        zr = np.where(np.isnan(zr), self.held_, zr)
        self.held_ = zr
        base = 0.0 if phys is None else float(phys[0, 0])
        row = feature_rows(model.features, zr[None], phys)[0]
        held = (row - model.mean) / model.std
        if self.buffer_ is None:
            self.buffer_ = np.tile(held, (model.features.history + 1, 1))
        else:
            self.buffer_[:-1] = self.buffer_[1:]
            self.buffer_[-1] = held
        vy, var = self._outputs(model, self.buffer_[model.tap_rows][None], np.array([base]))
        return float(vy[0]), float(var[0])

    def held_readings(self, stream: pd.DataFrame
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Reset, then the per-sample inputs of the features, as :meth:`run` computes them.

        Parameters
        ----------
        stream : DataFrame
            ``t`` [s] and the checkpoint's channels [SI].

        Returns
        -------
        t : ndarray, shape (n,)
            Time [s].
        z : ndarray, shape (n, len(channels))
            Readings [SI] in :attr:`required_channels` order, a missing one holding the last
            valid value (before the first: the training mean).
        physics : ndarray, shape (n, 2), or None
            The physics estimator's vy [m/s] and yaw rate [rad/s] (:data:`PHYSICS_OUTPUTS`;
            NaN for an output it lacks); ``None`` without a physics estimator.
        """
        self.validate_params()
        t, z = validate_stream(stream, self.required_channels)
        self.reset()
        model = self.model_
        phys = None
        if self.physics_ is not None:
            out = self.physics_.run(stream)
            phys = np.stack([out[k].to_numpy() if k in out else np.full(len(t), np.nan)
                             for k in PHYSICS_OUTPUTS], axis=1)
        z = pd.DataFrame(z).ffill().fillna(pd.Series(model.fill)).to_numpy()
        return t, z, phys

    def run(self, stream: pd.DataFrame) -> pd.DataFrame:
        """Reset, then estimate over a whole stream, batched; equal to the ``step`` loop.

        See :meth:`estimators.base.Estimator.run`; the state afterwards is the one the ``step``
        loop leaves, so ``step`` may continue the stream.
        """
        t, z, phys = self.held_readings(stream)
        model = self.model_
        base = np.zeros(len(t)) if phys is None else phys[:, 0]
        xn = (feature_rows(model.features, z, phys) - model.mean) / model.std
        hist = model.features.history
        padded = np.concatenate([np.repeat(xn[:1], hist, axis=0), xn])
        vy, var = np.empty(len(t)), np.empty(len(t))
        for a in range(0, len(t), _CHUNK):
            b = min(a + _CHUNK, len(t))
            idx = np.arange(a, b)[:, None] + model.tap_rows
            vy[a:b], var[a:b] = self._outputs(model, padded[idx], base[a:b])
        self.held_ = z[-1].copy()
        self.buffer_ = padded[len(padded) - hist - 1:].copy()
        self.t_prev_ = float(t[-1])
        frame = pd.DataFrame({"vy": vy, "vy_var": var})
        frame.insert(0, "t", t)
        return frame


class HybridEstimator(WindowNetEstimator):
    """Feed-forward network correcting the Luenberger observer (shipped ``hybrid``)."""

    def __init__(self, checkpoint: str | os.PathLike = "hybrid") -> None:
        super().__init__(checkpoint)



class HybridEKFEstimator(WindowNetEstimator):
    """Feed-forward network correcting the EKF (shipped ``hybrid_ekf``)."""

    def __init__(self, checkpoint: str | os.PathLike = "hybrid_ekf") -> None:
        super().__init__(checkpoint)


class FFNEstimator(WindowNetEstimator):
    """Feed-forward network on delayed portable inputs, no physics (shipped ``ffn``)."""

    def __init__(self, checkpoint: str | os.PathLike = "ffn") -> None:
        super().__init__(checkpoint)


class PortableEstimator(WindowNetEstimator):
    """The recommended learned estimator for real logs (shipped ``portable``): a feed-forward
    network on channels real logs carry, trained on the whole fleet with domain randomization
    (truth variants, library manoeuvres, roads, sensor faults), no vehicle-specific physics;
    see ``data/README.md`` for its selection and the leave-one-vehicle-out table."""

    def __init__(self, checkpoint: str | os.PathLike = "portable") -> None:
        super().__init__(checkpoint)


class GRUEstimator(WindowNetEstimator):
    """GRU over a decimated 400 ms window of portable inputs (shipped ``gru``)."""

    def __init__(self, checkpoint: str | os.PathLike = "gru") -> None:
        super().__init__(checkpoint)


class TCNEstimator(WindowNetEstimator):
    """Temporal convolution network over a decimated window (shipped ``tcn``)."""

    def __init__(self, checkpoint: str | os.PathLike = "tcn") -> None:
        super().__init__(checkpoint)


class TDNNEstimator(WindowNetEstimator):
    """Time-delay network over a decimated window (shipped ``tdnn``)."""

    def __init__(self, checkpoint: str | os.PathLike = "tdnn") -> None:
        super().__init__(checkpoint)


__all__ = ["FFNEstimator", "GRUEstimator", "HybridEKFEstimator", "HybridEstimator",
           "PortableEstimator", "TCNEstimator",
           "TDNNEstimator",
           "WindowNetEstimator", "load_model", "symmetric_head"]
