"""Lateral-velocity estimators behind one interface.

>>> import estimators
>>> est = estimators.make("ekf", mu_nominal=1.0)      # doctest: +SKIP
>>> estimate = est.run(stream)                           # doctest: +SKIP

Importing this package imports neither CasADi nor torch; an estimator's module is imported when
:func:`make` builds it. Writing a new estimator: see the README ("Writing an estimator"),
:class:`Estimator`, :mod:`estimators.validation` and :func:`estimators.testing.check_estimator`.
"""

from estimators.base import Estimator, NotResetError, Tags, clone
from estimators.registry import (
    EstimatorNameClashError,
    UnknownEstimatorError,
    available,
    get_class,
    make,
    ours,
    plugins,
)
from estimators.validation import InvalidParameterError, UnknownParameterError

__all__ = [
    "Estimator",
    "EstimatorNameClashError",
    "InvalidParameterError",
    "NotResetError",
    "Tags",
    "UnknownEstimatorError",
    "UnknownParameterError",
    "available",
    "clone",
    "get_class",
    "make",
    "ours",
    "plugins",
]
