"""The reference training protocol (reference 3.4.2) in PyTorch, resumable and seeded.

Protocol:

1. **search** -- split the windows (:func:`estimators.lstm.windows.split_windows`), fit the
   normalization on the training windows, train with Adam (lr 1e-3, betas (0.9, 0.99), eps 1e-8),
   batch 32, MSE on vy [(m/s)^2]; after each epoch evaluate the validation loss; stop after
   ``patience`` epochs without a new best (or at ``max_epochs``) and restore the best weights.
2. **retrain** (``retrain=True``, the reference) -- fresh initialisation (same seed),
   normalization refitted on training + validation, trained on training + validation for the best
   epoch count of phase 1, no early stopping (the validation windows are now training data).
3. **test** -- the final weights on the test windows: MSE [(m/s)^2] and RMSE [m/s].

Every epoch's shuffle comes from ``numpy.random.default_rng([seed, phase, epoch])`` and the
initialisation from ``torch.manual_seed(seed)``, so a run is reproducible on CPU (for a given
thread count) and a resumed run continues exactly as an uninterrupted one would from the
same epoch. State is saved after every epoch in ``work_dir`` (safetensors + JSON, no pickle);
an interruption loses at most the epoch in progress.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from estimators.lstm.config import TrainConfig
from estimators.lstm.network import LateralVelocityLSTM, parameter_count
from estimators.lstm.windows import (
    Normalization,
    WindowData,
    cut_windows,
    fit_normalization,
    split_windows,
)

PHASES = ("search", "retrain")
_PHASE_ID = {"search": 1, "retrain": 2}
STATE_FILE = "state.safetensors"
STATE_META = "state.json"
_EVAL_BATCH = 8192


class TrainingError(RuntimeError):
    """Training cannot proceed (e.g. a work folder from another configuration)."""


@dataclass
class Hooks:
    """Optional progress callbacks (the CLI draws a rich progress bar with them).

    ``epoch_start(phase, epoch, n_epochs_max, n_batches)``, ``batches(n_done)`` and
    ``epoch_end(record)`` where ``record`` is a dict (phase, epoch, train_loss, val_loss,
    seconds).
    """

    epoch_start: Callable[[str, int, int, int], None] | None = None
    batches: Callable[[int], None] | None = None
    epoch_end: Callable[[dict[str, Any]], None] | None = None


@dataclass
class TrainResult:
    """Outcome of :func:`train`.

    Attributes
    ----------
    weights : dict of str -> ndarray
        Canonical float32 weights of the final model.
    metadata : dict
        Checkpoint metadata (architecture, channels, normalization, configuration, dataset,
        split, epochs, history, losses); ready for :func:`checkpoint.save_checkpoint`.
    """

    weights: dict[str, np.ndarray]
    metadata: dict[str, Any] = field(default_factory=dict)


def resolve_device(device: str) -> torch.device:
    """``auto`` -> CUDA when present, else CPU; otherwise the named device."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def _seed_everything(seed: int, device: torch.device) -> None:
    torch.manual_seed(seed)
    # Deterministic kernels; CUDA's would need CUBLAS_WORKSPACE_CONFIG, so only warn there.
    torch.use_deterministic_algorithms(True, warn_only=device.type != "cpu")


class _Tensors:
    """Normalized samples and targets on the device, and batched window gathering."""

    def __init__(self, data: WindowData, norm: Normalization, device: torch.device) -> None:
        self.x = torch.as_tensor(norm.apply(data.x), dtype=torch.float32, device=device)
        self.y = torch.tensor(data.y, dtype=torch.float32, device=device)
        self.offsets = torch.as_tensor(data.offsets, device=device)
        self.device = device

    def batch(self, ends: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        e = torch.as_tensor(ends, device=self.device)
        return self.x[e[:, None] + self.offsets], self.y[e]


def evaluate(net: LateralVelocityLSTM, tensors: _Tensors, ends: np.ndarray) -> float:
    """Mean squared error [(m/s)^2] over the windows ending at ``ends``."""
    if len(ends) == 0:
        return math.nan
    net.eval()
    total = 0.0
    with torch.no_grad():
        for k in range(0, len(ends), _EVAL_BATCH):
            x, y = tensors.batch(ends[k:k + _EVAL_BATCH])
            total += float(torch.sum((net(x) - y) ** 2, dtype=torch.float64))
    return total / len(ends)


def _train_epoch(net, opt, tensors: _Tensors, ends: np.ndarray, rng: np.random.Generator,
                 batch_size: int, hooks: Hooks) -> float:
    net.train()
    order = ends[rng.permutation(len(ends))]
    total = 0.0
    report_every = 200
    loss_fn = torch.nn.functional.mse_loss
    for b, k in enumerate(range(0, len(order), batch_size)):
        x, y = tensors.batch(order[k:k + batch_size])
        opt.zero_grad(set_to_none=True)
        loss = loss_fn(net(x), y)
        loss.backward()
        opt.step()
        total += float(loss.detach()) * len(y)
        if hooks.batches is not None and (b + 1) % report_every == 0:
            hooks.batches(report_every)
    n_batches = math.ceil(len(order) / batch_size)
    if hooks.batches is not None and n_batches % report_every:
        hooks.batches(n_batches % report_every)
    return total / len(order)


# --- resumable state ----------------------------------------------------------------------------
def _state_key(config: TrainConfig, dataset_hash: str) -> dict[str, Any]:
    # The cap on epochs does not change the trajectory up to it: a run may resume with another.
    cfg = {k: v for k, v in config.to_json().items() if k != "max_epochs"}
    return {"config": cfg, "dataset_hash": dataset_hash}


def _save_state(work_dir: Path, key: dict, progress: dict, net, opt, best: dict | None) -> None:
    from safetensors.torch import save_file

    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    if best is not None:
        tensors.update({f"best.{k}": v.cpu().contiguous() for k, v in best.items()})
    opt_state = opt.state_dict()
    for idx, st in opt_state["state"].items():
        for name, value in st.items():
            tensors[f"adam.{idx}.{name}"] = torch.as_tensor(value).detach().cpu().contiguous()
    work_dir.mkdir(parents=True, exist_ok=True)
    tmp = work_dir / f".{STATE_FILE}.tmp"
    save_file(tensors, str(tmp))
    meta = {**key, **progress, "adam_param_groups": opt_state["param_groups"]}
    tmp_meta = work_dir / f".{STATE_META}.tmp"
    tmp_meta.write_text(json.dumps(meta, indent=1))
    os.replace(tmp, work_dir / STATE_FILE)
    os.replace(tmp_meta, work_dir / STATE_META)


def _load_state(work_dir: Path, key: dict) -> tuple[dict, dict[str, torch.Tensor]] | None:
    meta_path, state_path = work_dir / STATE_META, work_dir / STATE_FILE
    if not (meta_path.is_file() and state_path.is_file()):
        return None
    from safetensors.torch import load_file

    meta = json.loads(meta_path.read_text())
    if meta.get("config") != key["config"] or meta.get("dataset_hash") != key["dataset_hash"]:
        raise TrainingError(
            f"{work_dir} holds the state of another training (configuration or dataset hash "
            "differs); use another work folder or remove it to start over"
        )
    return meta, load_file(str(state_path))


def _restore(net, opt, tensors: dict[str, torch.Tensor], groups: list) -> dict | None:
    net.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    state: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("adam."):
            _, idx, name = k.split(".", 2)
            state.setdefault(int(idx), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": groups})
    best = {k[5:]: v for k, v in tensors.items() if k.startswith("best.")}
    return best or None


# --- the protocol --------------------------------------------------------------------------------
def train(
    samples: pd.DataFrame,
    config: TrainConfig,
    *,
    dataset_hash: str,
    work_dir: str | os.PathLike | None = None,
    device: str = "auto",
    hooks: Hooks | None = None,
) -> TrainResult:
    """Train the network on a dataset's samples by the reference protocol.

    Parameters
    ----------
    samples : DataFrame
        A dataset's samples table (``run_id``, ``t``, sensor channels, ``true_vy``).
    config : TrainConfig
        Network sizes, optimizer, split, stopping.
    dataset_hash : str
        :func:`vehicle.dataset.dataset_hash` of the dataset (recorded; a resumed run must match).
    work_dir : path-like, optional
        Folder for the per-epoch state; an existing state of the same configuration and dataset
        is resumed.
    device : str
        ``auto``, ``cpu``, ``cuda``, ...
    hooks : Hooks, optional
        Progress callbacks.

    Returns
    -------
    TrainResult
    """
    hooks = hooks or Hooks()
    dev = resolve_device(device)
    t_start = time.perf_counter()
    data = cut_windows(samples, config.channels, config.seq_len)
    split = split_windows(data, config.split, config.test_fraction, config.val_fraction,
                          config.seed)
    key = _state_key(config, dataset_hash)
    work = Path(work_dir) if work_dir is not None else None
    loaded = _load_state(work, key) if work is not None else None
    progress: dict[str, Any] = {"phase": "search", "epoch": 0, "history": [], "best_val": None,
                                "best_epoch": 0, "bad_epochs": 0, "done": False,
                                "stopped_early": False, "seconds": 0.0}
    if loaded is not None:
        progress = {k: loaded[0][k] for k in progress}
    phases = PHASES if config.retrain else PHASES[:1]
    net = opt = None
    best: dict | None = None
    for phase in phases[phases.index(progress["phase"]):]:
        train_ends, val_ends = split.train[::config.stride], split.val[::config.stride]
        if phase == "search":
            fit_ends, eval_ends, n_max = train_ends, val_ends, config.max_epochs
        else:
            fit_ends = np.sort(np.concatenate([train_ends, val_ends]))
            eval_ends, n_max = val_ends, progress["best_epoch"]
        norm = fit_normalization(data, fit_ends)
        tensors = _Tensors(data, norm, dev)
        _seed_everything(config.seed, dev)
        net = LateralVelocityLSTM(len(config.channels), config.hidden_size,
                                  config.dense_size).to(dev)
        opt = torch.optim.Adam(net.trainable_parameters(), lr=config.lr, betas=config.betas,
                               eps=config.eps)
        best = None
        if loaded is not None and progress["phase"] == phase and progress["epoch"] > 0:
            best = _restore(net, opt, loaded[1], loaded[0]["adam_param_groups"])
        loaded = None
        n_batches = math.ceil(len(fit_ends) / config.batch_size)
        while not progress["done"] and progress["epoch"] < n_max:
            epoch = progress["epoch"] + 1
            if hooks.epoch_start is not None:
                hooks.epoch_start(phase, epoch, n_max, n_batches)
            t0 = time.perf_counter()
            rng = np.random.default_rng([config.seed, _PHASE_ID[phase], epoch])
            train_loss = _train_epoch(net, opt, tensors, fit_ends, rng, config.batch_size, hooks)
            val_loss = evaluate(net, tensors, eval_ends)
            record = {"phase": phase, "epoch": epoch, "train_loss": train_loss,
                      "val_loss": val_loss, "seconds": time.perf_counter() - t0}
            progress["history"].append(record)
            progress["seconds"] += record["seconds"]
            progress["epoch"] = epoch
            if phase == "search":
                if progress["best_val"] is None or val_loss < progress["best_val"]:
                    progress["best_val"], progress["best_epoch"] = val_loss, epoch
                    progress["bad_epochs"] = 0
                    best = {k: v.detach().clone() for k, v in net.state_dict().items()}
                else:
                    progress["bad_epochs"] += 1
                    if progress["bad_epochs"] >= config.patience:
                        progress["done"] = progress["stopped_early"] = True
            if work is not None:
                _save_state(work, key, progress, net, opt, best)
            if hooks.epoch_end is not None:
                hooks.epoch_end(record)
        if phase == "search" and best is not None:
            net.load_state_dict(best)  # early stopping restores the best weights
        if phase != phases[-1]:
            progress.update(phase=phases[phases.index(phase) + 1], epoch=0, done=False)
            if work is not None:
                _save_state(work, key, progress, net, opt, None)
    assert net is not None
    test_loss = evaluate(net, tensors, split.test)
    search = [r for r in progress["history"] if r["phase"] == "search"]
    final = [r for r in progress["history"] if r["phase"] == phases[-1]]
    metadata = {
        "architecture": "LSTM(1 layer) -> last step -> dense ReLU -> 1",
        "channels": list(config.channels),
        "seq_len": config.seq_len,
        "hidden_size": config.hidden_size,
        "dense_size": config.dense_size,
        "target": "true_vy [m/s] at the window's last sample",
        "normalization": norm.to_json(),
        "normalization_fitted_on": ("training + validation windows" if config.retrain
                                    else "training windows"),
        "train_config": config.to_json(),
        "dataset": {"hash": dataset_hash, "n_runs": int(len(np.unique(data.run_of))),
                    "n_samples": int(len(data.x)), "n_windows": int(len(data.ends)),
                    "stride": config.stride,
                    "n_train_used": int(len(split.train[::config.stride])),
                    "n_val_used": int(len(split.val[::config.stride]))},
        "split": split.summary(),
        "epochs": {
            "search": len(search), "best_epoch": progress["best_epoch"],
            "stopped_early": progress["stopped_early"],
            "capped_at_max_epochs": not progress["stopped_early"],
            "retrain": len([r for r in progress["history"] if r["phase"] == "retrain"]),
        },
        "losses": {
            "unit": "(m/s)^2 (MSE of vy)",
            "train": final[-1]["train_loss"] if final else math.nan,
            "validation": progress["best_val"],
            "test": test_loss,
        },
        "test_rmse_m_s": math.sqrt(test_loss),
        "history": progress["history"],
        "training_seconds": progress["seconds"],
        "device": str(dev),
        "torch_threads": torch.get_num_threads(),
        "torch_version": torch.__version__,
    }
    metadata["parameter_count_trainable"] = parameter_count(net)
    metadata["total_seconds_this_session"] = time.perf_counter() - t_start
    return TrainResult(weights=net.cpu().to_numpy(), metadata=metadata)
