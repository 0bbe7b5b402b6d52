"""Estimator registry: names resolve through the entry-point group ``estimators``.

Ours are registered in ``pyproject.toml`` exactly as a third-party package registers its own,
so an installed plug-in appears in :func:`available` without touching this repository. Listing
names reads package metadata only; an estimator's module (and CasADi or torch) is imported when
:func:`make` builds one.
"""

from __future__ import annotations

import inspect
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from estimators.validation import UnknownParameterError

GROUP = "estimators"


class UnknownEstimatorError(KeyError):
    """No estimator is registered under the requested name."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


def _entry_points() -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def available() -> list[str]:
    """Names of every registered estimator, sorted."""
    return sorted(_entry_points())


def get_class(name: str) -> type:
    """The estimator class registered as ``name`` (imports its module)."""
    eps = _entry_points()
    if name not in eps:
        known = ", ".join(sorted(eps)) or "(none: is the package installed?)"
        raise UnknownEstimatorError(f"unknown estimator {name!r}; known estimators: {known}")
    return eps[name].load()


def make(name: str, **params: Any):
    """Build the estimator registered as ``name`` with the given parameters.

    Raises
    ------
    UnknownEstimatorError
        If no estimator has that name; the message lists the known ones.
    UnknownParameterError
        If a keyword is not a parameter of that estimator; the message lists the known ones.
    """
    cls = get_class(name)
    known = _constructor_params(cls)
    if known is not None:
        unknown = sorted(set(params) - set(known))
        if unknown:
            raise UnknownParameterError(
                f"{name}: unknown parameter(s) {', '.join(unknown)}; known parameters: "
                f"{', '.join(known) or '(none)'}"
            )
    return cls(**params)


def _constructor_params(cls: type) -> list[str] | None:
    """The constructor's keyword names, or ``None`` if it takes ``**kwargs`` (anything goes)."""
    sig = inspect.signature(cls.__init__)
    names = []
    for n, p in sig.parameters.items():
        if p.kind is p.VAR_KEYWORD:
            return None
        if n != "self" and p.kind is not p.VAR_POSITIONAL:
            names.append(n)
    return names
