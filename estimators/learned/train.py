"""Training protocol of the learned estimators: run-level split, early stopping within a time
budget, resumable, seeded.

Protocol (the honest one of issue 11, item 1):

1. **features** -- per run, the :class:`~estimators.learned.features.FeatureSpec` features; for
   a hybrid the physics estimator (e.g. ``luenberger``) is run over each whole run first and the
   target is the residual ``true_vy - vy_physics``;
2. **split by run** -- :func:`estimators.lstm.windows.split_windows` with ``kind="run"``: whole
   runs are held out as test and validation (never neighbouring windows of one record);
3. **stride** -- every ``stride``-th training and validation window is used (neighbouring 200 Hz
   windows are near copies); test windows are all scored;
4. **optimisation** -- Adam; ``mean_loss = "mse"``: MSE of the mean plus the Gaussian negative
   log-likelihood of the log-variance head with the mean detached (the variance head never
   trades accuracy of the mean for likelihood); ``"nll"``: the Gaussian NLL of both, so errors
   count with the predicted precision (a hybrid's small corrections in the observer's linear
   range are then fitted precisely instead of being drowned by the large residuals of
   saturated-tyre samples); after each epoch the validation loss (the MSE of vy with
   ``"mse"``, the NLL with ``"nll"``); stop after ``patience`` epochs
   without a new best, at ``max_epochs``, or once the training time exceeds ``budget_s``; the
   best weights are restored (no retraining on training + validation: the validation runs stay
   the stopping criterion);
5. **test** -- RMSE of vy [m/s] on the held-out runs, next to the physics estimate's RMSE on
   the same windows, NEES (mean of err^2 / vy_var) and the share of errors within 2 sigma.

Each epoch's shuffle comes from ``numpy.random.default_rng([seed, epoch])`` and the
initialisation from ``torch.manual_seed(seed)``; state is saved after every epoch in
``work_dir`` (safetensors + JSON, :mod:`estimators.lstm.train`'s format), so an interrupted run
resumes where it stopped and ends where an uninterrupted one would.

Command line: ``python -m estimators.learned.train --data DATASET --config hybrid --out STEM``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shlex
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from estimators.learned import checkpoint as ckpt_mod
from estimators.learned.estimator import make_model, symmetric_head
from estimators.learned.features import (
    PHYSICS_OUTPUTS,
    FeatureSpec,
    feature_rows,
    fit_mirror_normalization,
)
from estimators.learned.networks import KINDS, ArchSpec, NumpyNet, parameter_count
from estimators.lstm.config import TARGET
from estimators.lstm.windows import cut_windows, split_windows
from estimators.registry import make
from vehicle.channels import BASIC_NAMES
from vehicle.config import ConfigError, from_mapping, load_toml, param
from vehicle.errors import ArgumentParser, guarded_main

#: Folder of the shipped training configurations (``NAME.toml``).
CONFIG_DIR = Path(__file__).parent / "data" / "configs"
_EVAL_BATCH = 8192


@dataclass(frozen=True)
class LearnedTrainConfig:
    """Everything that defines a training run (loaded from a TOML file, see ``data/configs``).

    Fields carry units and ranges (:func:`vehicle.config.param`); :meth:`validate` checks the
    choices. ``budget_s`` and ``max_epochs`` do not change the trajectory up to where they stop
    it, so a run may resume with larger ones.
    """

    kind: str = param("1", default="ffn", doc="architecture: ffn, tdnn, gru or tcn")
    hidden: int = param("1", ge=1, le=1024, default=32, doc="units or channels")
    layers: int = param("1", ge=1, le=16, default=2, doc="layers or blocks")
    kernel: int = param("1", ge=2, le=16, default=3, doc="convolution kernel [taps]")
    channels: tuple[str, ...] = param("1", default=BASIC_NAMES, doc="sensor channels")
    kinematic: bool = param("1", default=True, doc="add ay - yaw_rate vx")
    physics: str = param("1", default="", doc="registered estimator to correct ('' = none)")
    physics_params: dict = param("1", default=None, doc="keyword arguments of the physics "
                                 "estimator")
    taps: tuple[int, ...] = param("sample", ge=0, le=4000, default=(80, 40, 20, 10, 5, 2, 0),
                                  doc="window delays at 200 Hz, decreasing, ending in 0")
    innovation: bool = param("1", default=False, doc="add yaw_rate - physics yaw rate")
    exclude: tuple[str, ...] = param("1", default=(), doc="features not given to the network")
    lr: float = param("1", gt=0, le=1, default=1e-3, doc="Adam learning rate")
    # Upper bounds: a slip of digits, not a choice (a batch of 1e9 windows fills any memory,
    # a budget of a year never stops); the taps reach back at most 20 s at 200 Hz.
    batch_size: int = param("1", ge=1, le=65536, default=256, doc="windows per step")
    patience: int = param("epoch", ge=1, le=1000, default=8, doc="early-stopping patience")
    max_epochs: int = param("epoch", ge=1, le=100_000, default=300, doc="cap on epochs")
    budget_s: float = param("s", gt=0, le=7 * 86400.0, default=480.0,
                            doc="cap on training time (at most a week)")
    stride: int = param("sample", ge=1, le=10_000, default=10, doc="use every stride-th window")
    var_weight: float = param("1", ge=0, le=100, default=1.0,
                              doc="weight of the variance head's NLL")
    mean_loss: str = param("1", default="mse", doc="mse: mean by MSE, variance by NLL with the "
                           "mean detached; nll: both by the Gaussian NLL (errors weighted by "
                           "the predicted precision)")
    test_fraction: float = param("1", gt=0, lt=1, default=0.1, doc="test share of runs")
    val_fraction: float = param("1", gt=0, lt=1, default=0.1, doc="validation share of rest")
    seed: int = param("1", ge=0, le=2**32 - 1, default=0, doc="seeds init, split and shuffles")
    members: int = param("1", ge=1, le=16, default=1, doc="ensemble members (same split, "
                         "own initialisation and shuffles)")

    def __post_init__(self) -> None:
        object.__setattr__(self, "physics_params", dict(self.physics_params or {}))
        self.validate()

    def validate(self, prefix: str = "") -> None:
        """Raise :class:`vehicle.config.ConfigError` on an invalid choice (named)."""
        if self.kind not in KINDS:
            raise ConfigError(f"{prefix}kind: expected one of {KINDS}, got {self.kind!r}")
        if self.mean_loss not in ("mse", "nll"):
            raise ConfigError(f"{prefix}mean_loss: expected 'mse' or 'nll', got "
                              f"{self.mean_loss!r}")
        try:
            self.arch()
        except ValueError as exc:
            raise ConfigError(f"{prefix}(features/arch): {exc}") from None

    def features(self) -> FeatureSpec:
        """The feature specification."""
        return FeatureSpec(channels=self.channels, kinematic=self.kinematic,
                           physics=self.physics or None, physics_params=self.physics_params,
                           taps=self.taps, innovation=self.innovation, exclude=self.exclude)

    def arch(self) -> ArchSpec:
        """The architecture."""
        f = self.features()
        return ArchSpec(self.kind, len(f.names), len(f.taps), self.hidden, self.layers,
                        self.kernel)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = dataclasses.asdict(self)
        d["channels"], d["taps"] = list(self.channels), list(self.taps)
        d["exclude"] = list(self.exclude)
        return d


def load_config(ref: str | os.PathLike, **overrides: Any) -> LearnedTrainConfig:
    """A configuration from a shipped name (``data/configs/NAME.toml``) or a TOML path, with
    keyword overrides (e.g. ``budget_s=60``)."""
    path = Path(ref)
    if not path.suffix:
        path = CONFIG_DIR / f"{ref}.toml"
    data = dict(load_toml(path)) if path.is_file() else None
    if data is None:
        known = sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))
        raise ConfigError(f"training configuration {str(ref)!r} not found; shipped: {known}")
    data.update({k: v for k, v in overrides.items() if v is not None})
    return from_mapping(LearnedTrainConfig, data)


# --- data ---------------------------------------------------------------------------------------
@dataclass
class Prepared:
    """Features, targets and split of a dataset for one configuration."""

    x: np.ndarray  # (n_samples, F) raw features
    base: np.ndarray  # (n_samples,) physics vy [m/s] (0 without physics)
    truth: np.ndarray  # (n_samples,) true vy [m/s]
    run_of: np.ndarray
    split: Any
    train: np.ndarray  # strided window ends
    val: np.ndarray
    test: np.ndarray  # all test window ends
    norm: Any
    target_scale_m_s: float
    info: dict[str, Any] = field(default_factory=dict)


def physics_estimate(samples: pd.DataFrame, spec: FeatureSpec) -> np.ndarray:
    """The physics estimator's vy [m/s] and yaw rate [rad/s] (NaN if it has no such output)
    over each run, in (run_id, t) order: shape (n, 2); zeros without physics."""
    s = samples.sort_values(["run_id", "t"], kind="stable")
    if spec.physics is None:
        return np.zeros((len(s), len(PHYSICS_OUTPUTS)))
    est = make(spec.physics, **spec.physics_params)
    cols = ["t", *est.required_channels]
    out = []
    for _, g in s.groupby("run_id", sort=True):
        o = est.run(g.loc[:, cols])
        out.append(np.stack([o[k].to_numpy() if k in o else np.full(len(o), np.nan)
                             for k in PHYSICS_OUTPUTS], axis=1))
    return np.concatenate(out)


def held_readings(samples: pd.DataFrame, channels: tuple[str, ...]) -> np.ndarray:
    """Channel readings (n, C) in ``samples``' order with the estimator's *no measurement* rule
    applied per run: a NaN or infinite reading (a logger dropout, a fault layer) holds the
    run's last valid one; before the first valid one, the first valid one. A channel with no
    valid reading in a run raises (nothing to learn from)."""
    z = samples.loc[:, list(channels)].astype(np.float64)
    z = z.where(np.isfinite(z.to_numpy()))
    runs = samples["run_id"].to_numpy()
    held = z.groupby(runs, sort=False).ffill()
    held = held.fillna(z.groupby(runs, sort=False).bfill())
    if held.isna().to_numpy().any():
        bad = held.columns[held.isna().any()].tolist()
        run = runs[held.isna().any(axis=1).to_numpy()][0]
        raise ValueError(f"samples: channel(s) {bad} have no finite reading in run {run}")
    return held.to_numpy()


def windows(samples: pd.DataFrame, config: LearnedTrainConfig, base: np.ndarray | None = None
            ) -> tuple[Any, np.ndarray, np.ndarray]:
    """Features and residual targets cut into windows.

    Returns
    -------
    data : estimators.lstm.windows.WindowData
        Raw features (``x``), residual targets (``y``), runs and window ends.
    base : ndarray (n,)
        The physics estimate's vy [m/s] per sample (0 without physics).
    truth : ndarray (n,)
        True vy [m/s] per sample.
    """
    spec = config.features()
    s = samples.sort_values(["run_id", "t"], kind="stable")
    phys = physics_estimate(s, spec) if base is None else base
    base = phys[:, 0]
    z = held_readings(s, spec.channels)
    x = feature_rows(spec, z, phys if spec.physics is not None else None)
    truth = s[TARGET].to_numpy(dtype=np.float64)
    frame = pd.DataFrame(x, columns=list(spec.names))
    frame.insert(0, "run_id", s["run_id"].to_numpy())
    frame.insert(1, "t", s["t"].to_numpy())
    frame[TARGET] = truth - base  # the network's target: the residual of the physics estimate
    return cut_windows(frame, spec.names, spec.history + 1), base, truth


def prepare(samples: pd.DataFrame, config: LearnedTrainConfig,
            base: np.ndarray | None = None) -> Prepared:
    """Features, residual targets, run-level split, strides and normalization.

    Parameters
    ----------
    samples : DataFrame
        A dataset's samples (``run_id``, ``t``, the channels, ``true_vy``), finite.
    config : LearnedTrainConfig
    base : ndarray (n, 2), optional
        Precomputed :func:`physics_estimate` (it is the slow part of a hybrid's preparation).
    """
    data, base, truth = windows(samples, config, base)
    split = split_windows(data, "run", config.test_fraction, config.val_fraction, config.seed)
    held_out = np.isin(data.run_of, np.r_[split.test_runs, split.val_runs])
    norm = fit_mirror_normalization(data.x[~held_out], config.features().names)
    residual = data.y[~held_out]
    scale = float(np.sqrt(np.mean(residual ** 2)))
    if not scale > 1e-9:
        raise ValueError("training residual is zero: nothing to learn")
    info = {"n_runs": int(len(np.unique(data.run_of))), "n_samples": int(len(data.x)),
            "n_windows": int(len(data.ends)), "stride": config.stride,
            "n_train_used": int(len(split.train[::config.stride])),
            "n_val_used": int(len(split.val[::config.stride]))}
    return Prepared(data.x, base, truth, data.run_of, split, split.train[::config.stride],
                    split.val[::config.stride], split.test, norm, scale, info)


# --- training -----------------------------------------------------------------------------------
def train(samples: pd.DataFrame, config: LearnedTrainConfig, *, dataset_hash: str,
          work_dir: str | os.PathLike | None = None, base: np.ndarray | None = None,
          command: str = "", log: Any = None, member: int = 0
          ) -> tuple[dict[str, np.ndarray], dict[str, Any], Prepared]:
    """Train by the protocol of the module notes.

    Parameters
    ----------
    samples : DataFrame
        The dataset's samples.
    config : LearnedTrainConfig
    dataset_hash : str
        Identity of the dataset (recorded; a resumed run must match).
    work_dir : path-like, optional
        Per-epoch state; an existing state of the same configuration and dataset is resumed.
    base : ndarray, optional
        Precomputed physics estimate (:func:`physics_estimate`).
    command : str
        The command line, recorded in the checkpoint.
    log : callable, optional
        ``log(str)`` per epoch.
    member : int
        Ensemble member: member 0 is seeded by ``seed`` alone, member ``k`` by ``seed + 7919 k``
        (initialisation) and ``[seed, epoch, k]`` (shuffles); the split is the same for all.

    Returns
    -------
    weights : dict
        Canonical float32 weights (best epoch).
    provenance : dict
        Checkpoint metadata (dataset, command, config, split, epochs, losses, history, test).
    prepared : Prepared
    """
    import torch

    from estimators.learned.torch_nets import WindowNet, to_numpy
    from estimators.lstm.train import _load_state, _restore, _save_state, _seed_everything

    prep = prepare(samples, config, base)
    spec, arch = config.features(), config.arch()
    dev = torch.device("cpu")
    xn = torch.as_tensor(prep.norm.apply(prep.x), dtype=torch.float32)
    yn = torch.as_tensor((prep.truth - prep.base) / prep.target_scale_m_s, dtype=torch.float32)
    parity = torch.as_tensor(spec.parity, dtype=torch.float32)
    delays = torch.as_tensor(np.asarray(spec.taps))

    def batch(ends: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        e = torch.as_tensor(ends)
        return xn[e[:, None] - delays], yn[e]

    def head(net, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        g = net(torch.cat([w, w * parity]))
        b = len(w)
        return 0.5 * (g[:b, 0] - g[b:, 0]), 0.5 * (g[:b, 1] + g[b:, 1])

    def evaluate(net, ends: np.ndarray) -> tuple[float, float]:
        """MSE of the mean [(normalized)^2] and mean NLL over windows."""
        net.eval()
        se = nll = 0.0
        with torch.no_grad():
            for k in range(0, len(ends), _EVAL_BATCH):
                w, y = batch(ends[k:k + _EVAL_BATCH])
                m, lv = head(net, w)
                se += float(torch.sum((m - y) ** 2, dtype=torch.float64))
                nll += float(torch.sum(0.5 * (lv + (y - m) ** 2 * torch.exp(-lv)),
                                       dtype=torch.float64))
        return se / len(ends), nll / len(ends)

    _seed_everything(config.seed + 7919 * member, dev)
    net = WindowNet(arch)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    cfg = {k: v for k, v in config.to_json().items()
           if k not in ("budget_s", "max_epochs", "members")}
    if member:  # member 0 keeps the single network's key (its state may be resumed as one)
        cfg["member"] = member
    key = {"config": cfg, "dataset_hash": dataset_hash}
    work = Path(work_dir) if work_dir is not None else None
    progress: dict[str, Any] = {"epoch": 0, "history": [], "best_val": None, "best_epoch": 0,
                                "bad_epochs": 0, "done": False, "stopped_by": None,
                                "seconds": 0.0}
    best = None
    loaded = _load_state(work, key) if work is not None else None
    if loaded is not None:
        progress = {k: loaded[0].get(k, v) for k, v in progress.items()}
        best = _restore(net, opt, loaded[1], loaded[0]["adam_param_groups"])
        if progress["stopped_by"] in ("budget", "max_epochs"):
            progress["done"] = False  # a larger cap may continue it
    while not progress["done"]:
        if progress["epoch"] >= config.max_epochs:
            progress.update(done=True, stopped_by="max_epochs")
            break
        if progress["seconds"] >= config.budget_s:
            progress.update(done=True, stopped_by="budget")
            break
        epoch = progress["epoch"] + 1
        t0 = time.perf_counter()
        net.train()
        shuffle = [config.seed, epoch] + ([member] if member else [])
        order = prep.train[np.random.default_rng(shuffle).permutation(len(prep.train))]
        total = 0.0
        for k in range(0, len(order), config.batch_size):
            w, y = batch(order[k:k + config.batch_size])
            m, lv = head(net, w)
            mse = torch.mean((m - y) ** 2)
            if config.mean_loss == "nll":
                loss = torch.mean(0.5 * (lv + (y - m) ** 2 * torch.exp(-lv)))
            else:
                nll = torch.mean(0.5 * (lv + (y - m.detach()) ** 2 * torch.exp(-lv)))
                loss = mse + config.var_weight * nll
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(mse.detach()) * len(y)
        val_mse, val_nll = evaluate(net, prep.val)
        s2 = prep.target_scale_m_s ** 2
        record = {"epoch": epoch, "train_mse": total / len(order) * s2, "val_mse": val_mse * s2,
                  "val_nll": val_nll, "seconds": time.perf_counter() - t0}
        progress["history"].append(record)
        progress["seconds"] += record["seconds"]
        progress["epoch"] = epoch
        crit = val_nll if config.mean_loss == "nll" else record["val_mse"]
        if progress["best_val"] is None or crit < progress["best_val"]:
            progress.update(best_val=crit, best_epoch=epoch, bad_epochs=0)
            best = {k: v.detach().clone() for k, v in net.state_dict().items()}
        else:
            progress["bad_epochs"] += 1
            if progress["bad_epochs"] >= config.patience:
                progress.update(done=True, stopped_by="patience")
        if work is not None:
            _save_state(work, key, progress, net, opt, best)
        if log is not None:
            log(f"epoch {epoch}: train {record['train_mse']:.3e} val {record['val_mse']:.3e} "
                f"(m/s)^2, nll {val_nll:.3f}, {record['seconds']:.1f} s")
    if work is not None:
        _save_state(work, key, progress, net, opt, best)
    if best is not None:
        net.load_state_dict(best)
    weights = to_numpy(net)
    test = test_metrics(prep, spec, arch, weights)
    provenance = {
        "target": "true_vy - vy_physics [m/s] at the window's last sample"
                  if spec.physics else "true_vy [m/s] at the window's last sample",
        "dataset": {"hash": dataset_hash, **prep.info},
        "command": command,
        "train_config": config.to_json(),
        "normalization_fitted_on": "training runs' samples",
        "split": prep.split.summary(),
        "epochs": {"run": progress["epoch"], "best_epoch": progress["best_epoch"],
                   "stopped_by": progress["stopped_by"], "patience": config.patience,
                   "max_epochs": config.max_epochs, "budget_s": config.budget_s},
        "losses": {"unit": "(m/s)^2 (MSE of vy)",
                   "train": progress["history"][-1]["train_mse"] if progress["history"]
                   else math.nan,
                   "validation": min(h["val_mse"] for h in progress["history"])
                   if progress["history"] else math.nan,
                   "early_stopping_criterion": "validation NLL" if config.mean_loss == "nll"
                   else "validation MSE",
                   "best_criterion": progress["best_val"], "test": test["rmse_m_s"] ** 2},
        "test": test,
        "history": progress["history"],
        "training_seconds": progress["seconds"],
        "torch_threads": torch.get_num_threads(),
        "torch_version": torch.__version__,
        "seed": config.seed,
        "member": member,
    }
    if spec.physics is not None:  # what the physics estimator was when the network learned it
        provenance["physics_estimator_params"] = {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in make(spec.physics, **spec.physics_params).get_params().items()}
    return weights, provenance, prep


def test_metrics(prep: Prepared, spec: FeatureSpec, arch: ArchSpec,
                 weights: Mapping[str, np.ndarray] | list) -> dict[str, float]:
    """Held-out-run metrics of the NumPy model (what the estimator runs): RMSE [m/s] of vy and
    of the physics estimate alone, NEES and the 2-sigma coverage."""
    members = weights if isinstance(weights, list) else [weights]
    model = make_model([NumpyNet(arch, w) for w in members], spec, prep.norm,
                       prep.target_scale_m_s, {})
    xn = prep.norm.apply(prep.x)
    ends = prep.test
    vy = np.empty(len(ends))
    var = np.empty(len(ends))
    delays = np.asarray(spec.taps)
    for k in range(0, len(ends), _EVAL_BATCH):
        e = ends[k:k + _EVAL_BATCH]
        m, v = symmetric_head(model, xn[e[:, None] - delays])
        vy[k:k + len(e)] = prep.base[e] + prep.target_scale_m_s * m
        var[k:k + len(e)] = prep.target_scale_m_s ** 2 * v
    err = vy - prep.truth[ends]
    return {"rmse_m_s": float(np.sqrt(np.mean(err ** 2))),
            "physics_rmse_m_s": float(np.sqrt(np.mean((prep.base[ends] - prep.truth[ends]) ** 2))),
            "nees": float(np.mean(err ** 2 / var)),
            "within_2sigma": float(np.mean(np.abs(err) <= 2 * np.sqrt(var))),
            "n_windows": int(len(ends))}


def ensemble_provenance(provs: list[dict[str, Any]], prep: Prepared,
                        config: LearnedTrainConfig, members: list) -> dict[str, Any]:
    """Provenance of an ensemble: member 0's (dataset, split, command), every member's epochs,
    losses and history, and the held-out metrics of the ensemble itself."""
    test = test_metrics(prep, config.features(), config.arch(), members)
    first = provs[0]
    return {**first, "test": test,
            "losses": {**first["losses"], "test": test["rmse_m_s"] ** 2,
                       "train": [p["losses"]["train"] for p in provs],
                       "validation": [p["losses"]["validation"] for p in provs]},
            "epochs": {**first["epochs"], "run": [p["epochs"]["run"] for p in provs],
                       "best_epoch": [p["epochs"]["best_epoch"] for p in provs],
                       "stopped_by": [p["epochs"]["stopped_by"] for p in provs]},
            "history": [h | {"member": p["member"]} for p in provs for h in p["history"]],
            "training_seconds": sum(p["training_seconds"] for p in provs),
            "member_tests": [p["test"] for p in provs]}


def describe(name: str, meta: Mapping[str, Any]) -> str:
    """A checkpoint's training table in markdown (for ``data/README.md``), from its JSON."""
    ep, t, d, sp = meta["epochs"], meta["test"], meta["dataset"], meta["split"]
    arch = meta["arch"]
    lines = [
        f"## `{name}` ({arch['kind']}, {meta['parameter_count']:,} parameters)", "",
        "```", meta.get("command", ""), "```", "",
        f"- features: {', '.join(meta['feature_names'])}; taps {meta['features']['taps']} "
        f"samples; physics: {meta['features']['physics'] or 'none'}",
        f"- dataset hash `{d['hash']}` ({d['n_runs']} runs, {d['n_windows']:,} windows; "
        f"stride {d['stride']}: {d['n_train_used']:,} training / {d['n_val_used']:,} "
        "validation windows used)",
        f"- split by run (seed {meta['seed']}): {len(sp['test_runs'])} test runs, "
        f"{len(sp['val_runs'])} validation runs; test windows all scored ({t['n_windows']:,})",
        f"- epochs: {ep['run']} run, best {ep['best_epoch']}, stopped by {ep['stopped_by']} "
        f"(patience {ep['patience']}, cap {ep['max_epochs']} epochs, budget "
        f"{ep['budget_s']:.0f} s); training time {meta['training_seconds']:.0f} s, "
        f"{meta['torch_threads']} torch thread(s), torch {meta['torch_version']}",
        f"- members: {meta.get('members', 1)} (budget per member)",
        f"- held-out runs: vy RMSE {t['rmse_m_s']:.4f} m/s ("
        f"{'physics estimate alone' if meta['features']['physics'] else 'vy = 0'} "
        f"{t['physics_rmse_m_s']:.4f} m/s), NEES {t['nees']:.2f}, within 2 sigma "
        f"{t['within_2sigma']:.3f}", "",
        "| member | epoch | train MSE [(m/s)^2] | validation MSE [(m/s)^2] | validation NLL "
        "| s |",
        "|---|---|---|---|---|---|",
    ]
    for h in meta["history"]:
        lines.append(f"| {h.get('member', 0)} | {h['epoch']} | {h['train_mse']:.3e} | "
                     f"{h['val_mse']:.3e} | {h['val_nll']:.3f} | {h['seconds']:.1f} |")
    return "\n".join(lines) + "\n"


# --- command line -------------------------------------------------------------------------------
def load_samples(folder: str | os.PathLike) -> tuple[pd.DataFrame, str]:
    """A dataset folder's samples and hash (``dataset.json``'s, else computed)."""
    folder = Path(folder)
    samples = pd.read_parquet(folder / "samples.parquet")
    meta = folder / "dataset.json"
    if meta.is_file():
        digest = json.loads(meta.read_text()).get("hash")
        if digest:
            return samples, str(digest)
    return samples, str(pd.util.hash_pandas_object(samples, index=False).sum())


def fit_checkpoint(samples: pd.DataFrame, digest: str, config: LearnedTrainConfig,
                   out: str | os.PathLike, *, work_dir: str | os.PathLike, command: str,
                   extra: Mapping[str, Any] | None = None, log: Any = None
                   ) -> tuple[Path, dict[str, Any]]:
    """Train every member of ``config`` on ``samples`` and write ``OUT.safetensors/.json``.

    Parameters
    ----------
    samples : DataFrame
        Training dataset's samples (``run_id`` unique per run).
    digest : str
        The dataset's identity (a resumed run must match it).
    config : LearnedTrainConfig
    out : path-like
        Checkpoint stem.
    work_dir : path-like
        Resumable state (member ``k > 0`` in ``WORK/mK``) and the physics-pass cache.
    command : str
        The command that reproduces the checkpoint (recorded).
    extra : mapping, optional
        More provenance (package version, commit, dataset attributes), merged in.
    log : callable, optional
        ``log(str)`` per epoch.

    Returns
    -------
    path : Path
        The checkpoint written.
    provenance : dict
        Its training metadata.
    """
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    spec = config.features()
    say = log or (lambda _m: None)
    base = None
    if spec.physics is not None:  # the physics pass is slow: cache it beside the state
        tag = json.dumps(["vy,yaw_rate", digest, spec.physics, spec.physics_params],
                         sort_keys=True)
        cache = work / f"physics-{hashlib.sha256(tag.encode()).hexdigest()[:16]}.npy"
        cache_meta = cache.with_suffix(".json")
        if cache.is_file() and cache_meta.is_file() and cache_meta.read_text() == tag:
            base = np.load(cache)
        else:
            t0 = time.perf_counter()
            base = physics_estimate(samples, spec)
            np.save(cache, base)
            cache_meta.write_text(tag)
            say(f"physics estimate ({spec.physics}) in {time.perf_counter() - t0:.0f} s")
    members, provs = [], []
    for k in range(config.members):
        if config.members > 1:
            say(f"member {k + 1} of {config.members}")
        w, prov, prep = train(samples, config, dataset_hash=digest,
                              work_dir=work if k == 0 else work / f"m{k}", base=base,
                              command=command, log=log, member=k)
        members.append(w)
        provs.append(prov)
    if config.members > 1:
        prov = ensemble_provenance(provs, prep, config, members)
    prov = {**prov, **(extra or {})}
    path = ckpt_mod.save(out, config.arch(), spec, prep.norm, prep.target_scale_m_s,
                         members if config.members > 1 else members[0], prov)
    return Path(path), prov


@guarded_main
def main(argv: list[str] | None = None) -> int:
    """``python -m estimators.learned.train``: train one configuration, write a checkpoint."""
    p = ArgumentParser(prog="python -m estimators.learned.train",
                                description="Train a learned estimator (run-level split, "
                                "early stopping within a time budget, resumable).")
    p.add_argument("--data", required=True, help="dataset folder (study simulate --out)")
    p.add_argument("--config", default="hybrid", help="shipped configuration name or TOML")
    p.add_argument("--out", required=True, help="checkpoint stem (writes STEM.safetensors, "
                   "STEM.json)")
    p.add_argument("--work-dir", default=None, help="resumable state (default: STEM.work)")
    p.add_argument("--budget-s", type=float, default=None, help="override budget_s [s]")
    p.add_argument("--max-epochs", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    config = load_config(args.config, budget_s=args.budget_s, max_epochs=args.max_epochs,
                         seed=args.seed)
    samples, digest = load_samples(args.data)
    command = "python -m estimators.learned.train " + " ".join(shlex.quote(a) for a in
                                                               (argv or sys.argv[1:]))
    work = Path(args.work_dir or f"{args.out}.work")
    out, prov = fit_checkpoint(samples, digest, config, args.out, work_dir=work,
                               command=command, log=print)
    t = prov["test"]
    print(f"{out}: {parameter_count(config.arch()) * config.members} parameters, epochs "
          f"{prov['epochs']}, test "
          f"RMSE {t['rmse_m_s']:.4f} m/s (physics alone {t['physics_rmse_m_s']:.4f}), NEES "
          f"{t['nees']:.2f}, within 2 sigma {t['within_2sigma']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
