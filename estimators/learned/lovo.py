"""Leave-one-vehicle-out evaluation of a learned estimator (issue 11, item 3).

For each vehicle ``v`` of a fleet (one dataset per vehicle, simulated by the caller, e.g. with
``vehicle.simulate.simulate(grid, vehicle=name)``):

- its runs are split by run (:func:`estimators.lstm.windows.split_windows`, the configuration's
  fractions and seed); its **test runs** are the common yardstick;
- **same-vehicle**: a model trained on ``v``'s other runs (the protocol of
  :func:`estimators.learned.train.train`), scored on ``v``'s test runs;
- **cross-vehicle**: a model trained on every run of the *other* vehicles (its own run split
  for early stopping), scored on the same test runs of ``v``, which it has never seen from any
  car of that kind.

The ratio cross / same is issue 11's criterion (within 1.5). Run ids are made unique per
vehicle (``vehicle index * 10**6 + run_id``), so runs of two cars never merge.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import pandas as pd

from estimators.learned.train import (
    LearnedTrainConfig,
    Prepared,
    load_config,
    load_samples,
    test_metrics,
    train,
    windows,
)
from estimators.lstm.windows import cut_windows, split_windows
from vehicle.errors import ArgumentParser, guarded_main

_RUN_OFFSET = 10 ** 6


def _renumber(samples: pd.DataFrame, k: int) -> pd.DataFrame:
    s = samples.copy()
    if s["run_id"].max() >= _RUN_OFFSET:
        raise ValueError(f"run_id must be < {_RUN_OFFSET} to be renumbered per vehicle")
    s["run_id"] = s["run_id"].astype(np.int64) + k * _RUN_OFFSET
    return s


def vehicle_test_runs(samples: pd.DataFrame, config: LearnedTrainConfig) -> tuple[int, ...]:
    """The run ids a vehicle's dataset holds out as test (the training protocol's split)."""
    data = cut_windows(samples, ("t",), 1)  # the split depends on the runs only
    split = split_windows(data, "run", config.test_fraction, config.val_fraction, config.seed)
    return tuple(split.test_runs)


def _score(weights, config: LearnedTrainConfig, trained: Prepared, samples: pd.DataFrame
           ) -> dict[str, float]:
    """Metrics of a trained model (its normalization and scale) on every window of
    ``samples``."""
    data, base, truth = windows(samples, config)
    scored = Prepared(data.x, base, truth, data.run_of, None, data.ends[:0], data.ends[:0],
                      data.ends, trained.norm, trained.target_scale_m_s)
    return test_metrics(scored, config.features(), config.arch(), weights)


def leave_one_vehicle_out(datasets: Mapping[str, pd.DataFrame], config: LearnedTrainConfig,
                          *, log: Callable[[str], None] | None = None
                          ) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Same-vehicle and cross-vehicle RMSE per held-out vehicle.

    Parameters
    ----------
    datasets : mapping
        Vehicle name -> samples table (``run_id``, ``t``, channels, ``true_vy``); at least two
        vehicles, each with enough runs for a run split.
    config : LearnedTrainConfig
        The model and protocol (a configuration without a vehicle-specific physics estimator
        is the portable case).
    log : callable, optional
        Progress lines.

    Returns
    -------
    table : DataFrame
        One row per vehicle: ``vehicle``, ``n_test_runs``, ``rmse_same_m_s``,
        ``rmse_cross_m_s``, ``ratio`` (cross / same), ``trained_on`` (comma list).
    details : dict
        Per vehicle: test run ids and the training provenance of both models.
    """
    if len(datasets) < 2:
        raise ValueError(f"leave-one-vehicle-out needs at least 2 vehicles, got "
                         f"{list(datasets)}")
    names = list(datasets)
    numbered = {n: _renumber(datasets[n], k) for k, n in enumerate(names)}
    rows, details = [], {}
    for name in names:
        own = numbered[name]
        test_runs = vehicle_test_runs(own, config)
        test_samples = own[own["run_id"].isin(test_runs)]
        same_train = own[~own["run_id"].isin(test_runs)]
        others = pd.concat([numbered[o] for o in names if o != name], ignore_index=True)
        results = {}
        for label, data in (("same", same_train), ("cross", others)):
            if log is not None:
                log(f"{name}: training the {label}-vehicle model on {data['run_id'].nunique()}"
                    " runs")
            weights, prov, prep = train(data, config, dataset_hash=f"lovo:{name}:{label}")
            results[label] = (_score(weights, config, prep, test_samples), prov)
        same, cross = results["same"][0]["rmse_m_s"], results["cross"][0]["rmse_m_s"]
        rows.append({"vehicle": name, "n_test_runs": len(test_runs), "rmse_same_m_s": same,
                     "rmse_cross_m_s": cross, "ratio": cross / same,
                     "trained_on": ",".join(o for o in names if o != name)})
        details[name] = {"test_runs": [int(r) for r in test_runs],
                         "same": results["same"][1], "cross": results["cross"][1]}
    return pd.DataFrame(rows), details


@guarded_main
def main(argv: list[str] | None = None) -> int:
    """``python -m estimators.learned.lovo --config ffn NAME=DATASET NAME=DATASET ...``.

    Each dataset is one vehicle's training grid, e.g. ``study simulate --grid train --vehicle
    bmw_320i --out /tmp/fleet/bmw_320i``. Prints the table (markdown) and writes it as CSV with
    ``--out``.
    """
    p = ArgumentParser(prog="python -m estimators.learned.lovo",
                                description="Leave-one-vehicle-out evaluation.")
    p.add_argument("datasets", nargs="*", help="NAME=FOLDER, one per vehicle")
    p.add_argument("--fleet", default=None, help="parent folder of per-vehicle datasets "
                   "(python -m study.training_data fleet_train --out DIR): every subfolder "
                   "holding a dataset.json is one vehicle, named by the subfolder")
    p.add_argument("--config", default="ffn", help="training configuration (name or TOML)")
    p.add_argument("--budget-s", type=float, default=None, help="override budget_s per model")
    p.add_argument("--out", default=None, help="CSV file for the table (JSON of the provenance "
                   "beside it)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    import json
    import shlex
    import sys
    from pathlib import Path

    import torch

    torch.set_num_threads(args.threads)
    items = list(args.datasets)
    if args.fleet:
        items += [f"{d.name}={d}" for d in sorted(Path(args.fleet).iterdir())
                  if (d / "dataset.json").is_file()]
    fleet, hashes = {}, {}
    for item in items:
        name, sep, folder = item.partition("=")
        if not sep:
            p.error(f"dataset {item!r}: expected NAME=FOLDER")
        fleet[name], hashes[name] = load_samples(folder)
    config = load_config(args.config, budget_s=args.budget_s)
    table, details = leave_one_vehicle_out(fleet, config, log=print)
    print(table.to_markdown(index=False, floatfmt=".4f") if _has_tabulate() else table)
    if args.out:
        table.to_csv(args.out, index=False, float_format="%.6g")
        command = "python -m estimators.learned.lovo " + " ".join(
            shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
        meta = {"command": command, "config": config.to_json(), "dataset_hashes": hashes,
                "torch_threads": torch.get_num_threads(), "torch_version": torch.__version__,
                "models": {v: {k: {"epochs": d[k]["epochs"],
                                   "training_seconds": d[k]["training_seconds"],
                                   "n_train_used": d[k]["dataset"]["n_train_used"],
                                   "n_val_used": d[k]["dataset"]["n_val_used"]}
                               for k in ("same", "cross")} | {"test_runs": d["test_runs"]}
                           for v, d in details.items()}}
        Path(args.out).with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    return 0


def _has_tabulate() -> bool:
    try:
        import tabulate  # noqa: F401
    except ImportError:
        return False
    return True


if __name__ == "__main__":
    raise SystemExit(main())
