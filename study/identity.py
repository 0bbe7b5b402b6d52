"""What an estimate depends on, for its cache key: code, parameters and the files they name.

An estimator told ``vehicle="sedan_d"`` reads a TOML; one told a checkpoint name reads a JSON
and a weights file. Their names do not change when the files do, so the key holds what they
resolve to, as the estimator declares it:

* the estimator's ``identity()`` hook (:meth:`estimators.base.Estimator.identity`): by default
  the contents of every parameter declared a file
  (:class:`estimators.validation.FileParameter`, whatever the parameter's name), so an edited
  file is a new key and a reformatted one is not;
* for an undeclared string parameter that names an existing file, that file's bytes (a
  plug-in that declares nothing is still not served stale estimates of an edited file);
* the source of the estimator's package and of ``vehicle``'s parameter layer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from study.atomic import file_sha256
from study.cache import NOT_SIMULATOR, source_hash
from study.provenance import estimator_provenance


def _file_like(value: Any) -> Path | None:
    if isinstance(value, str | Path) and str(value) and len(str(value)) < 4096:
        p = Path(value)
        try:
            if p.is_file():
                return p
        except OSError:  # a name that is not a valid path on this OS
            return None
    return None


def undeclared_files(est: Any, params: dict[str, Any]) -> dict[str, Any]:
    """Name and SHA-256 of each file that an undeclared string parameter names.

    Parameters
    ----------
    est : Estimator
        The estimator (its :meth:`~estimators.base.Estimator.file_parameters` are left out:
        its identity hook resolves them).
    params : dict
        Its parameters (``get_params()``).
    """
    declared = est.file_parameters() if hasattr(est, "file_parameters") else {}
    return {name: {"file": str(path), "sha256": file_sha256(path)}
            for name, value in params.items()
            if name not in declared and (path := _file_like(value)) is not None}


def estimator_identity(entry: Any, est: Any) -> dict[str, Any]:
    """Everything an estimator's output depends on except the stream (for the cache key).

    Parameters
    ----------
    entry : study.tasks.EstimatorEntry
        The estimator's entry (name, class, parameters).
    est : Estimator or None
        An instance built from ``entry``; None when it cannot be built (the key then holds
        the error: the estimator fails in its cells with the message).

    Returns
    -------
    dict
        JSON-able; its digest is part of each estimate's cache key.
    """
    cls = entry.cls
    ident: dict[str, Any] = {
        "name": entry.name, "class": f"{cls.__module__}.{cls.__qualname__}",
        "source": source_hash(cls.__module__),
        # The estimators' parameter layer lives in vehicle (parameter types, tyre
        # characteristics): an edit there changes model-based estimates.
        "vehicle_source": source_hash("vehicle", NOT_SIMULATOR)}
    if est is None:
        return {**ident, "params": dict(entry.params), "identity": "not built"}
    params = est.get_params() if hasattr(est, "get_params") else dict(entry.params)
    ident.update(params=params, files=undeclared_files(est, params),
                 provenance=estimator_provenance(est))
    hook = getattr(est, "identity", None)
    try:
        ident["identity"] = dict(hook()) if callable(hook) else {}
    except Exception as exc:  # the estimator then fails in its cells with the message
        ident["identity"] = f"identity() failed: {type(exc).__name__}: {exc}"
    return ident
