"""Lateral-velocity estimators behind one interface.

>>> import estimators
>>> est = estimators.make("ekf", mu_nominal=1.0)      # doctest: +SKIP
>>> estimate = est.run(stream)                           # doctest: +SKIP

Importing this package imports neither CasADi nor torch; an estimator's module is imported when
:func:`make` builds it.
"""

from estimators.base import Estimator, NotResetError, Tags, clone
from estimators.registry import UnknownEstimatorError, available, get_class, make

__all__ = [
    "Estimator",
    "NotResetError",
    "Tags",
    "UnknownEstimatorError",
    "available",
    "clone",
    "get_class",
    "make",
]
