"""Luenberger observer on the linear single-track model, gains scheduled on vx."""

from __future__ import annotations

from estimators.observers import ScheduledObserver


class LuenbergerObserver(ScheduledObserver):
    """``dx/dt = A x + B delta + L (y - C x - D delta)``, ``eig(A - L C) = k eig(A)``.

    ``A, B, C, D`` and ``L`` are scheduled on ``|vx|`` (see :mod:`estimators.observers`);
    ``L`` comes from pole placement with python-control. Parameters: see
    :class:`estimators.observers.ScheduledObserver`.
    """
