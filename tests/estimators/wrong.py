"""A deliberately wrong estimator: a registered estimator whose vy output is corrupted (issue 23).

:class:`WrongVy` builds the estimator ``estimator`` with ``params`` and corrupts its ``vy``:

- ``"zero"``: vy = 0;
- ``"scale"``: vy x ``factor``;
- ``"delay"``: vy of ``delay_s`` earlier (the last estimate at or before ``t - delay_s``; 0
  before the first): 0.5 s is 100 samples at 200 Hz.

It is an :class:`~estimators.base.Estimator` like any other (``run`` equals the ``step`` loop,
``estimators.testing.check_estimator`` passes), so the checks of ``tests/estimators/checks.py``
run on it; attributes it lacks (``carry_``, ``events_``, ``r_std_``, ...) are the wrapped
estimator's, so a check that reaches into the state reaches the real one.
"""

from __future__ import annotations

from collections import deque
from typing import Any, ClassVar

import numpy as np
import pandas as pd

import estimators
from estimators.base import Estimator, validate_stream
from estimators.validation import InstanceOf, Interval, Nullable, Options

MODES = ("zero", "scale", "delay")


class WrongVy(Estimator):
    """``estimator`` (a registered name) built with ``params``, its vy corrupted by ``mode``."""

    outputs: ClassVar[tuple[str, ...]] = ("vy",)
    _parameter_constraints = {
        "estimator": Options(("ekf", "linear_kf", "ukf", "ekf_mu", "luenberger",
                              "sliding_mode", "kinematic")),
        "params": Nullable(InstanceOf(dict)),
        "mode": Options(MODES),
        "factor": Interval(None, None, closed="neither"),
        "delay_s": Interval(0.0, None, closed="left"),
    }

    def __init__(self, estimator: str = "ekf", params: dict | None = None, mode: str = "zero",
                 factor: float = 2.0, delay_s: float = 0.5) -> None:
        self.estimator = estimator
        self.params = params
        self.mode = mode
        self.factor = factor
        self.delay_s = delay_s

    def _inner(self) -> Estimator:
        return estimators.make(self.estimator, **(self.params or {}))

    @property
    def required_channels(self) -> tuple[str, ...]:  # type: ignore[override]
        inner = self.__dict__.get("inner_")  # built by reset: the step loop's hot path
        return (self._inner() if inner is None else inner).required_channels

    def __getattr__(self, name: str) -> Any:
        # Only called where normal lookup fails: the wrapped estimator's state.
        inner = self.__dict__.get("inner_")
        if name.startswith("__") or inner is None:
            raise AttributeError(name)
        return getattr(inner, name)

    def _reset(self) -> None:
        self.inner_ = self._inner().reset()
        self.past_: deque[tuple[float, float]] = deque()

    def _step(self, t: float, dt: float, z: tuple[float, ...]) -> tuple[float, ...]:
        sample = dict(zip(self.inner_.required_channels, z, strict=True))
        sample["t"] = t
        vy = float(self.inner_.step(sample)["vy"])
        if self.mode == "zero":
            return (0.0,)
        if self.mode == "scale":
            return (self.factor * vy,)
        past, when = self.past_, t - self.delay_s
        past.append((t, vy))
        while len(past) >= 2 and past[1][0] <= when:
            past.popleft()
        return (past[0][1] if past[0][0] <= when else 0.0,)

    def run(self, stream: pd.DataFrame) -> pd.DataFrame:
        """The wrapped estimator's ``run`` (its fast path), then the corruption; equal to the
        ``step`` loop."""
        self.validate_params()
        t, _ = validate_stream(stream, self.required_channels)
        self.reset()
        raw = self.inner_.run(stream)["vy"].to_numpy()
        if self.mode == "zero":
            vy = np.zeros_like(raw)
        elif self.mode == "scale":
            vy = self.factor * raw
        else:
            idx = np.searchsorted(t, t - self.delay_s, side="right") - 1
            vy = np.where(idx >= 0, raw[np.maximum(idx, 0)], 0.0)
            # The step loop's state after the stream: the samples the delay still needs.
            keep = max(int(idx[-1]), 0)
            self.past_ = deque(zip(t[keep:].tolist(), raw[keep:].tolist(), strict=True))
        self.t_prev_ = float(t[-1])
        return pd.DataFrame({"t": t, "vy": vy})


def wrong(estimator: str, mode: str, **fixed: Any):
    """A factory ``make(**params)`` of :class:`WrongVy` around ``estimator`` built with
    ``fixed`` and ``params``."""

    def make(**params: Any) -> WrongVy:
        return WrongVy(estimator=estimator, params={**fixed, **params}, mode=mode)

    return make


