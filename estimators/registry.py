"""Estimator registry: names resolve through entry points.

The group is ``lateral_velocity.estimators`` (:data:`GROUP`); the older, un-namespaced group
``estimators`` (:data:`LEGACY_GROUP`) is still read, so plug-ins registered there keep working.
A name in both resolves to the namespaced one (a package moving to the new group), unless two
different distributions registered it. Two different estimators registered under one name
(by two plug-ins, or by one in each group) are a clash: :func:`get_class` refuses the name,
naming both, instead of picking one silently. Ours are registered in ``pyproject.toml``
exactly as a third-party package registers its own, so an installed plug-in appears in
:func:`available` without touching this repository (reinstall a package after editing its entry
points: ``pip install -e .``). Listing names reads package metadata only; an estimator's module
(and CasADi or torch) is imported when :func:`make` builds one.
"""

from __future__ import annotations

import inspect
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from estimators.validation import UnknownParameterError

GROUP = "lateral_velocity.estimators"
LEGACY_GROUP = "estimators"
#: The distribution that ships this package (its estimators are "ours").
DISTRIBUTION = "lateral-velocity-toolkit"


class UnknownEstimatorError(KeyError):
    """No estimator is registered under the requested name."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class EstimatorNameClashError(LookupError):
    """Two installed distributions register different estimators under one name."""


def _origin(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    by = f" (distribution {dist.metadata['Name']})" if dist is not None else ""
    return f"{ep.value!r} in group {ep.group!r}{by}"


def _dist_name(ep: EntryPoint) -> str | None:
    dist = getattr(ep, "dist", None)
    return None if dist is None else dist.metadata["Name"]


def _scan() -> tuple[dict[str, EntryPoint], dict[str, tuple[EntryPoint, EntryPoint]]]:
    """Name -> entry point, and name -> the two entry points of each clash."""
    eps: dict[str, EntryPoint] = {}
    clashes: dict[str, tuple[EntryPoint, EntryPoint]] = {}
    for group in (LEGACY_GROUP, GROUP):
        seen: dict[str, EntryPoint] = {}
        for ep in entry_points(group=group):
            prev = seen.get(ep.name)
            if prev is not None and prev.value != ep.value:  # two targets in one group
                clashes.setdefault(ep.name, (prev, ep))
            seen[ep.name] = ep
        for name, ep in seen.items():
            old = eps.get(name)
            # Across groups the namespaced one wins, unless another distribution set it.
            if (old is not None and old.value != ep.value and _dist_name(old) is not None
                    and _dist_name(ep) is not None and _dist_name(old) != _dist_name(ep)):
                clashes.setdefault(name, (old, ep))
            eps[name] = ep
    return eps, clashes


def _entry_points() -> dict[str, EntryPoint]:
    return _scan()[0]


def available() -> list[str]:
    """Names of every registered estimator (ours and installed plug-ins), sorted."""
    return sorted(_entry_points())


def _is_ours(ep: EntryPoint) -> bool:
    dist = getattr(ep, "dist", None)
    if dist is not None:
        return dist.metadata["Name"] == DISTRIBUTION
    return ep.value.split(":")[0].split(".")[0] == "estimators"  # no metadata: by module


def ours() -> list[str]:
    """Names registered by this distribution (not by installed plug-ins), sorted."""
    return sorted(name for name, ep in _entry_points().items() if _is_ours(ep))


def plugins() -> list[str]:
    """Names registered by other installed distributions (third-party plug-ins), sorted."""
    return sorted(name for name, ep in _entry_points().items() if not _is_ours(ep))


def get_class(name: str) -> type:
    """The estimator class registered as ``name`` (imports its module).

    Raises
    ------
    UnknownEstimatorError
        No estimator has that name (the message lists the known ones).
    EstimatorNameClashError
        Two different estimators are registered under that name (the message names both).
    """
    eps, clashes = _scan()
    if name in clashes:
        first, second = clashes[name]
        raise EstimatorNameClashError(
            f"estimator name {name!r} is registered twice: {_origin(first)} and "
            f"{_origin(second)}; uninstall one of the two packages or rename its entry point")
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
    check_keywords(cls, params, name)
    return cls(**params)


def check_keywords(cls: type, params: Any, name: str | None = None) -> None:
    """Raise :class:`UnknownParameterError` if a key of ``params`` is not a constructor
    parameter of ``cls`` (the message lists the known ones; ``name`` labels it, default the
    class name). A constructor taking ``**kwargs`` accepts anything."""
    known = _constructor_params(cls)
    if known is None:
        return
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise UnknownParameterError(
            f"{name or cls.__name__}: unknown parameter(s) {', '.join(unknown)}; known "
            f"parameters: {', '.join(known) or '(none)'}"
        )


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
