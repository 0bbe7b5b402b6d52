"""Training data for the LSTM: windows cut per run, normalization, splits (NumPy only).

A *window* is identified by the index of its last sample in the dataset's samples table (sorted
by run and time); it covers that sample and the ``seq_len - 1`` before it **of the same run**, so
no window ever crosses two runs. Its target is the true lateral velocity at its last sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from estimators.lstm.config import TARGET


@dataclass(frozen=True)
class Normalization:
    """Per-channel affine normalization ``(x - mean) / std`` (SI units in, unitless out).

    Parameters
    ----------
    channels : tuple of str
        Channel names, in input order.
    mean, std : ndarray, shape (n_channels,)
        Mean and standard deviation per channel, in the channel's SI unit.
    """

    channels: tuple[str, ...]
    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, channels: tuple[str, ...]) -> Normalization:
        """Fit on samples ``x`` (n, n_channels); a constant channel gets std 1 (no division by
        zero, and it stays constant)."""
        x = np.asarray(x, dtype=np.float64)
        mean = x.mean(axis=0)
        std = x.std(axis=0)
        std = np.where(std > 1e-12, std, 1.0)
        return cls(tuple(channels), mean, std)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Normalize ``x`` (..., n_channels) in float64."""
        return (np.asarray(x, dtype=np.float64) - self.mean) / self.std

    def to_json(self) -> dict:
        """JSON-ready dict: channel -> {mean, std}."""
        return {c: {"mean": float(m), "std": float(s)}
                for c, m, s in zip(self.channels, self.mean, self.std, strict=True)}

    @classmethod
    def from_json(cls, d: dict, channels: tuple[str, ...]) -> Normalization:
        """Inverse of :meth:`to_json` for the given channel order."""
        missing = [c for c in channels if c not in d]
        if missing:
            raise ValueError(f"normalization lacks channels {missing}")
        mean = np.array([float(d[c]["mean"]) for c in channels])
        std = np.array([float(d[c]["std"]) for c in channels])
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ValueError("normalization holds non-finite or non-positive values")
        return cls(tuple(channels), mean, std)


@dataclass(frozen=True)
class WindowData:
    """Samples of every run, concatenated, and the valid window ends.

    Attributes
    ----------
    x : ndarray, shape (n_samples, n_channels), float64
        Raw sensor channels [SI units], runs one after another, each sorted by time.
    y : ndarray, shape (n_samples,), float64
        Target (true lateral velocity [m/s]) at each sample.
    run_of : ndarray, shape (n_samples,), int64
        Run id of each sample.
    ends : ndarray, int64
        Indices of samples that end a full window (at least ``seq_len - 1`` samples of the same
        run before them).
    channels : tuple of str
    seq_len : int
    """

    x: np.ndarray
    y: np.ndarray
    run_of: np.ndarray
    ends: np.ndarray
    channels: tuple[str, ...]
    seq_len: int

    @property
    def offsets(self) -> np.ndarray:
        """Sample offsets of a window relative to its end, oldest first."""
        return np.arange(-(self.seq_len - 1), 1)

    def windows(self, ends: np.ndarray) -> np.ndarray:
        """Raw windows ending at ``ends``: shape (len(ends), seq_len, n_channels)."""
        return self.x[np.asarray(ends)[:, None] + self.offsets]


def cut_windows(samples: pd.DataFrame, channels: tuple[str, ...], seq_len: int) -> WindowData:
    """Cut every full window of every run (never across runs).

    Parameters
    ----------
    samples : DataFrame
        A dataset's samples table: ``run_id``, ``t``, the sensor channels and ``true_vy``.
    channels : tuple of str
        Input channels.
    seq_len : int
        Window length [samples].

    Raises
    ------
    ValueError
        If a column is missing or a value is non-finite.
    """
    missing = [c for c in ("run_id", "t", *channels, TARGET) if c not in samples.columns]
    if missing:
        raise ValueError(f"samples lack column(s) {missing}")
    s = samples.sort_values(["run_id", "t"], kind="stable")
    x = s.loc[:, list(channels)].to_numpy(dtype=np.float64)
    y = s[TARGET].to_numpy(dtype=np.float64)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("training samples must be finite (no missing measurements)")
    run_of = s["run_id"].to_numpy(dtype=np.int64)
    # Position of each sample inside its run: a window ends where that is >= seq_len - 1.
    start = np.r_[True, run_of[1:] != run_of[:-1]]
    first = np.maximum.accumulate(np.where(start, np.arange(len(run_of)), 0))
    ends = np.flatnonzero(np.arange(len(run_of)) - first >= seq_len - 1)
    return WindowData(x, y, run_of, ends, tuple(channels), int(seq_len))


@dataclass(frozen=True)
class Split:
    """Window ends of the training, validation and test sets.

    Attributes
    ----------
    kind : {"random", "run"}
    train, val, test : ndarray of int64
        Window ends (indices into :class:`WindowData` samples), sorted.
    test_runs : tuple of int
        Held-out runs (``run`` split only; empty for ``random``).
    val_runs : tuple of int
    """

    kind: str
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    test_runs: tuple[int, ...] = ()
    val_runs: tuple[int, ...] = ()

    def summary(self) -> dict:
        """JSON-ready description (counts, held-out runs)."""
        return {"kind": self.kind, "n_train": int(len(self.train)), "n_val": int(len(self.val)),
                "n_test": int(len(self.test)), "test_runs": list(self.test_runs),
                "val_runs": list(self.val_runs)}


def split_windows(data: WindowData, kind: str, test_fraction: float, val_fraction: float,
                  seed: int) -> Split:
    """Split the windows.

    ``random`` (the reference, 3.4.2): ``test_fraction`` of the windows at random as test,
    ``val_fraction`` of the rest as validation. Neighbouring windows of a 200 Hz record are
    nearly duplicates, so this split measures interpolation, not generalisation. ``run``: the
    same fractions of whole runs are held out.
    """
    rng = np.random.default_rng([seed, 7])
    if kind == "random":
        perm = rng.permutation(data.ends)
        n_test = int(round(test_fraction * len(perm)))
        n_val = int(round(val_fraction * (len(perm) - n_test)))
        test, val, train = perm[:n_test], perm[n_test:n_test + n_val], perm[n_test + n_val:]
        return Split("random", np.sort(train), np.sort(val), np.sort(test))
    if kind == "run":
        runs = np.unique(data.run_of)
        perm = rng.permutation(runs)
        n_test = max(1, int(round(test_fraction * len(perm))))
        n_val = max(1, int(round(val_fraction * (len(perm) - n_test))))
        if n_test + n_val >= len(perm):
            raise ValueError(f"split by run needs more than {n_test + n_val} runs")
        test_runs, val_runs = np.sort(perm[:n_test]), np.sort(perm[n_test:n_test + n_val])
        run_of_end = data.run_of[data.ends]
        in_test = np.isin(run_of_end, test_runs)
        in_val = np.isin(run_of_end, val_runs)
        return Split("run", data.ends[~in_test & ~in_val], data.ends[in_val], data.ends[in_test],
                     tuple(int(r) for r in test_runs), tuple(int(r) for r in val_runs))
    raise ValueError(f"split must be 'random' or 'run', got {kind!r}")


def fit_normalization(data: WindowData, ends: np.ndarray) -> Normalization:
    """Normalization fitted on the samples of the given windows only (each sample once)."""
    used = np.unique((np.asarray(ends)[:, None] + data.offsets).ravel())
    return Normalization.fit(data.x[used], data.channels)
