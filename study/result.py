"""What a run produces and how it reports progress: the runner's types.

:class:`StudyResult` is everything a report needs; :class:`ProgressHook` is what the runner
reports its stages to (the CLI's rich bars, :class:`study.progress.RichProgress`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import pandas as pd

from study.config import ScoringPolicy, WarmupPolicy
from study.tasks import EstimatorEntry

#: Metric rows of a failed (estimator, cell): every accuracy metric, NaN.
FAILED_METRICS = ("rmse_vy", "mae_vy", "max_abs_error_vy", "rmse_sideslip_deg", "nrmse_vy",
                  "us_per_step")
METRICS_COLUMNS = ["estimator", "cell", "speed_kmh", "mu", "metric", "unit", "value", "error"]


class ProgressHook(Protocol):
    """What the runner reports progress to (the CLI's rich bars implement it)."""

    def start(self, stage: str, total: int) -> None: ...

    def advance(self, stage: str, n: int = 1) -> None: ...


class NullProgress:
    """A progress hook that shows nothing."""

    def start(self, stage: str, total: int) -> None:
        pass

    def advance(self, stage: str, n: int = 1) -> None:
        pass


@dataclass
class StudyResult:
    """Everything a report needs.

    Attributes
    ----------
    name : str
        Study name.
    cells : DataFrame
        One row per cell: ``cell``, ``run_id``, ``speed_kmh``, ``mu`` and the other run fields.
    estimators : list of EstimatorEntry
        The estimators run, in report order.
    skipped : dict
        Estimators not selected by default, and why.
    metrics : DataFrame
        The tidy table (:data:`METRICS_COLUMNS`): one row per estimator, cell and metric.
    estimates : DataFrame
        ``estimator``, ``cell``, ``t`` and the estimate columns of every successful task.
    truth : DataFrame
        ``cell``, ``t``, ``true_vy``, ``true_sideslip`` (for figures).
    failures : DataFrame
        ``estimator``, ``cell``, ``error`` of every failed task.
    warmup : WarmupPolicy
        The warm-up policy the metrics used.
    scoring : ScoringPolicy
        The speed gate the metrics used.
    provenance : dict
        See :func:`run_on_dataset`.
    stats : dict
        ``simulated`` (bool), ``estimated`` (tasks run now), ``cached`` (tasks from cache),
        ``wall_s`` and per-stage times [s].
    """

    name: str
    cells: pd.DataFrame
    estimators: list[EstimatorEntry]
    skipped: dict[str, str]
    metrics: pd.DataFrame
    estimates: pd.DataFrame
    truth: pd.DataFrame
    failures: pd.DataFrame
    warmup: WarmupPolicy
    provenance: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    scoring: ScoringPolicy = ScoringPolicy()

    def table(self, metric: str) -> pd.DataFrame:
        """One metric as a wide table: index (estimator, cell), the value."""
        m = self.metrics[self.metrics["metric"] == metric]
        return m.set_index(["estimator", "cell"])["value"]
