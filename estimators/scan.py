"""Estimators whose whole behaviour is one symbolic step, compiled once, for ``step`` and ``run``.

A :class:`ScanEstimator` defines its step once, as a symbolic CasADi function
``(carry, row, consts) -> (carry_next, row_out)`` (:func:`estimators.codegen.compiled_scan`):
``carry`` is everything the estimator remembers from one sample to the next, ``row`` one
sample's readings (and the sample's precomputed inputs, e.g. a gain schedule's matrices),
``consts`` what stays fixed over a stream. There is no Python twin of that step:

* :meth:`~estimators.base.Estimator.step` evaluates the compiled step on the rows of one
  sample;
* :meth:`~estimators.base.Estimator.run` evaluates the same compiled step, looped over all the
  rows of a record in generated C.

So ``run`` equals the ``step`` loop by construction (the same machine code on the same
numbers), and streaming continues from the state ``run`` leaves. A sample whose interval is
integrated in several sub-steps becomes several rows, the last one (``final`` = 1) the sample
itself; what a sub-step count depends on (a gap in the time stamps, a gain schedule) is the
subclass's :meth:`ScanEstimator._substeps`.

Messages are not numbers: the graph returns per-sample flags (and the values a message quotes)
in ``row_out``, and :meth:`ScanEstimator._record` turns the flagged rows into ``events_`` and
``rejected_``; its field ``flagged`` (any event on the sample) keeps the check one comparison
per sample.

Every row starts with the fields of :data:`ROW_HEAD`: ``t`` [s], ``dt`` [s] (the interval to
the previous sample, 0 on a stream's first), ``h`` [s] (the sub-step, ``dt / n_sub``),
``final`` (1 on a sample's own row), then the readings ``value`` (0 where missing) and ``ok``
(1 where the reading is finite), then the subclass's extra fields.
"""

from __future__ import annotations

from collections import Counter
from typing import ClassVar

import numpy as np
import pandas as pd

from estimators.base import DIAGNOSTIC_COLUMNS, Estimator, validate_stream
from estimators.codegen import Layout, ScanFunction, ScanWorkspace

#: The fields every row starts with (see the module docstring).
ROW_HEAD = ("t", "dt", "h", "final")


def row_layout(n_channels: int, extra: dict[str, int] | None = None) -> Layout:
    """The row layout of a scan estimator reading ``n_channels`` channels.

    Parameters
    ----------
    n_channels : int
        Number of readings per sample (the estimator's ``required_channels``).
    extra : dict of str to int, optional
        Further per-row fields (name -> size), after the readings.
    """
    return Layout({**{name: 1 for name in ROW_HEAD}, "value": n_channels, "ok": n_channels,
                   **(extra or {})})


class ScanEstimator(Estimator):
    """Base of the estimators defined by one compiled symbolic step (module docstring).

    Subclasses set :attr:`row_layout` and :attr:`out_layout` (with fields ``y``: the outputs in
    :attr:`outputs` order, ``flagged``: 1 where :meth:`_record` has something to record, and,
    with ``tags.gives_nis``, ``nis`` and ``nis_dof``), and implement :meth:`_scan`,
    :meth:`_start` (the carry and constants of a new stream), :meth:`_record`, and where needed
    :meth:`_substeps`. :meth:`_reset` loads what the step needs and then calls
    :meth:`_start`.

    Attributes
    ----------
    carry_ : ndarray
        The carried state after the last sample (layout: the subclass's carry layout).
    consts_ : ndarray
        The constants of the stream.
    events_ : list of (float, str)
        ``(t, reason)`` of every recorded event (rejections, restarts, ...).
    rejected_ : Counter
        Channel -> number of samples rejected.
    """

    row_layout: ClassVar[Layout]
    out_layout: ClassVar[Layout]

    # --- to implement ---------------------------------------------------------------------
    def _scan(self) -> ScanFunction:
        """The compiled step of this estimator's configuration (cached by the subclass)."""
        raise NotImplementedError

    def _start(self) -> tuple[np.ndarray, np.ndarray]:
        """``(carry, consts)`` of a new stream (after the subclass's set-up in ``_reset``)."""
        raise NotImplementedError

    def _substeps(self, t: np.ndarray, z: np.ndarray, dt: np.ndarray
                  ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Sub-step count per sample (None: one each) and the samples' extra row fields.

        Parameters
        ----------
        t, z, dt : ndarray
            Time stamps [s], readings (NaN where missing) and intervals [s] of the samples.

        Returns
        -------
        n_sub : ndarray of int, shape (n,), or None
            Rows per sample (>= 1).
        extra : ndarray, shape (n, n_extra), or None
            The extra fields of :attr:`row_layout` (those after ``ok``), in its order.
        """
        return None, None

    def _record(self, t: float, z: np.ndarray, out: np.ndarray) -> None:
        """Record the events of one flagged sample: its time [s], readings and output row."""

    # --- shared ---------------------------------------------------------------------------
    def _reset(self) -> None:
        self.__dict__.pop("ws_", None)
        self.__dict__.pop("last_out_", None)
        self._flag_index = self.out_layout.index("flagged")
        self._y = self.out_layout["y"]
        self._has_substeps = type(self)._substeps is not ScanEstimator._substeps
        self.events_: list[tuple[float, str]] = []
        self.rejected_: Counter[str] = Counter()
        self.carry_, self.consts_ = self._start()

    def _rows(self, t: np.ndarray, z: np.ndarray, dt0: float) -> tuple[np.ndarray, np.ndarray]:
        """The rows of samples ``t``, ``z`` and the index of each sample's own row."""
        lay = self.row_layout
        n = len(t)
        dt = np.empty(n)
        dt[0] = dt0
        dt[1:] = np.diff(t)
        n_sub, extra = self._substeps(t, z, dt)
        rows = np.empty((n, lay.size))
        rows[:, lay.index("t")] = t
        rows[:, lay.index("dt")] = dt
        rows[:, lay.index("h")] = dt if n_sub is None else dt / n_sub
        rows[:, lay.index("final")] = 1.0
        ok = np.isfinite(z)
        rows[:, lay["value"]] = np.where(ok, z, 0.0)
        rows[:, lay["ok"]] = ok
        if extra is not None:
            rows[:, lay["ok"].stop:] = extra
        if n_sub is None or np.all(n_sub == 1):
            return rows, np.arange(n)
        rows = rows[np.repeat(np.arange(n), n_sub)]
        last = np.cumsum(n_sub) - 1
        rows[:, lay.index("final")] = 0.0
        rows[last, lay.index("final")] = 1.0
        return rows, last

    def _advance_many(self, t: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Advance over samples ``t`` [s], ``z`` (after reset or earlier samples).

        Returns each sample's output row (:attr:`out_layout`).
        """
        rows, own = self._rows(t, z, self._interval(float(t[0])))
        carry, outs = self._scan()(self.carry_, rows, self.consts_)
        if len(own) != len(rows):
            outs = outs[own]
        for i in np.flatnonzero(outs[:, self._flag_index] > 0).tolist():
            self._record(float(t[i]), z[i], outs[i])
        self.carry_ = carry
        self.t_prev_ = float(t[-1])
        return outs

    def _advance(self, t: float, z: tuple[float, ...]) -> tuple[float, ...]:
        # One streamed sample: the same compiled step on the sample's rows, in buffers kept
        # for the stream (a workspace), so a step costs little more than the step itself.
        dt = self._interval(t)
        n_sub, extra = 1, ()
        if self._has_substeps:
            counts, fields = self._substeps(np.array([t]), np.array([z], dtype=float),
                                            np.array([dt]))
            n_sub = 1 if counts is None else int(counts[0])
            extra = () if fields is None else fields[0].tolist()
        ws = self.__dict__.get("ws_")
        if ws is None or n_sub > ws.max_rows:
            if n_sub > 64:  # a long gap: the general path
                out = self._advance_many(np.array([t]), np.array([z], dtype=float))[0]
                self.last_out_ = out
                return tuple(out[self._y].tolist())
            ws = self.ws_ = ScanWorkspace(self._scan())
        if ws._carries[ws._cur] is not self.carry_:
            ws.load(self.carry_)
        if ws.consts_of is not self.consts_:
            ws.consts[:] = self.consts_
            ws.consts_of = self.consts_
        row = [t, dt, dt / n_sub, 1.0, *[v if v == v else 0.0 for v in z],
               *[1.0 if v == v else 0.0 for v in z], *extra]
        rows = ws.rows
        if n_sub == 1:
            rows[0] = row
        else:
            rows[:n_sub] = row
            rows[:n_sub - 1, self.row_layout.index("final")] = 0.0
        self.carry_ = ws(n_sub)
        out = ws.outs[n_sub - 1]
        self.t_prev_ = t
        self.last_out_ = out
        values = out.tolist()
        if values[self._flag_index] > 0:
            self._record(t, np.array(z, dtype=float), out.copy())
        return tuple(values[self._y])

    def __getstate__(self) -> dict:
        # The workspace holds addresses of this process's buffers: rebuilt where needed.
        state = self.__dict__.copy()
        state.pop("ws_", None)
        if "carry_" in state:
            state["carry_"] = np.array(state["carry_"])
        if "last_out_" in state:
            state["last_out_"] = np.array(state["last_out_"])
        return state

    def run(self, stream: pd.DataFrame) -> pd.DataFrame:
        """Reset, then estimate over a whole stream in one compiled loop.

        The same compiled step as :meth:`step`, looped in C: equal to the ``step`` loop (and
        streaming continues from where ``run`` stops). See
        :meth:`estimators.base.Estimator.run`.
        """
        self.validate_params()
        t, z = validate_stream(stream, self.required_channels)
        self.reset()
        outs = self._advance_many(t, z)
        self.last_out_ = outs[-1]
        frame = pd.DataFrame(outs[:, self.out_layout["y"]], columns=list(self.outputs))
        frame.insert(0, "t", t)
        if self.tags.gives_nis:
            for name in DIAGNOSTIC_COLUMNS:
                frame[name] = outs[:, self.out_layout.index(name)]
        return frame

    def diagnostics(self) -> dict[str, float]:
        """Diagnostics of the last sample: with ``tags.gives_nis``, ``nis`` and ``nis_dof``."""
        if not self.tags.gives_nis or "last_out_" not in self.__dict__:
            return {}
        lay = self.out_layout
        return {"nis": float(self.last_out_[lay.index("nis")]),
                "nis_dof": float(self.last_out_[lay.index("nis_dof")])}

    def carried(self, name: str) -> np.ndarray:
        """A copy of field ``name`` of the carried state (the subclass's carry layout)."""
        return self.carry_[self.carry_layout()[name]].copy()

    def carry_layout(self) -> Layout:
        """The layout of :attr:`carry_` (subclass)."""
        raise NotImplementedError
