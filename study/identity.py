"""What an estimate depends on, for its cache key: code, parameters and the files they name.

An estimator told ``vehicle="sedan_d"`` reads a preset TOML; one told a checkpoint name reads
a JSON and a weights file. Their names do not change when the files do, so the cache key
hashes what they resolve to:

* an estimator's own ``identity()`` hook, where it has one (a mapping of content hashes of
  everything it reads; the optional hook of :class:`estimators.base.Estimator`);
* for parameters that name parameter files, the loaded parameter set (``vehicle`` -> the
  plant's :func:`vehicle.params.load_vehicle` and the estimators' single-track
  :func:`estimators.params.load_single_track`, ``noise`` -> :func:`estimators.noise.load_noise`,
  ``sensor_spec`` -> :func:`vehicle.sensors.load_sensor_spec`), so an edited preset or file
  is a new key and a reformatted one is not;
* for a ``checkpoint`` parameter, the bytes of the checkpoint's weights and metadata files;
* for any other string parameter naming an existing file, that file's bytes;
* the source of the estimator's package and of ``vehicle``'s parameter layer.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from study.atomic import file_sha256

#: Names of the optional estimator hook returning content hashes of what it reads.
IDENTITY_HOOK = "identity"


def _file_like(value: Any) -> Path | None:
    if isinstance(value, str | Path) and str(value) and len(str(value)) < 4096:
        p = Path(value)
        try:
            if p.is_file():
                return p
        except OSError:  # a name that is not a valid path on this OS
            return None
    return None


def _vehicle_contents(value: Any) -> Any:
    """What a ``vehicle`` name or file resolves to, for either kind of vehicle file.

    An estimator's ``vehicle`` is a truth-plant preset/file or (``estimators.params``) a
    single-track file; one name may exist as both (``sedan_d``). Every kind that loads is
    hashed, so an edit of either file is a new key whichever the estimator reads.
    """
    from vehicle.config import to_mapping
    from vehicle.params import load_vehicle

    out: dict[str, Any] = {}
    errors = []
    try:
        out["plant"] = to_mapping(load_vehicle(value))
    except Exception as exc:  # not a plant file: maybe a single-track one
        errors.append(f"{type(exc).__name__}: {exc}")
    try:
        from estimators.params import load_single_track

        out["single_track"] = to_mapping(load_single_track(value))
    except Exception as exc:  # not a single-track file (or that layer is absent)
        errors.append(f"{type(exc).__name__}: {exc}")
    if not out:
        raise ValueError("; ".join(errors))
    return out


def _sensor_contents(value: Any) -> Any:
    from vehicle.config import to_mapping
    from vehicle.sensors import load_sensor_spec

    return to_mapping(load_sensor_spec(value))


def _checkpoint_contents(value: Any) -> Any:
    from estimators.lstm.checkpoint import checkpoint_paths

    return {p.name: file_sha256(p) for p in checkpoint_paths(value) if p.is_file()}


def _noise_contents(value: Any) -> Any:
    from estimators.noise import load_noise
    from vehicle.config import to_mapping

    return to_mapping(load_noise(value))


#: Parameter name -> what its value resolves to.
RESOLVERS = {"vehicle": _vehicle_contents, "sensor_spec": _sensor_contents,
             "noise": _noise_contents, "checkpoint": _checkpoint_contents}


def resolved_contents(params: Mapping[str, Any]) -> dict[str, Any]:
    """The contents that an estimator's parameters name, by parameter.

    Parameters
    ----------
    params : mapping
        Constructor parameters (``get_params()``).

    Returns
    -------
    dict
        Parameter name -> the loaded parameter set or file hashes; parameters that name
        nothing are left out. A value that cannot be resolved gives the error text (the
        estimator then fails in its cells with the real message; the key still differs).
    """
    out: dict[str, Any] = {}
    for name, value in params.items():
        if value is None:
            continue
        resolver = RESOLVERS.get(name)
        try:
            if resolver is not None and isinstance(value, str | Path):
                out[name] = resolver(value)
            elif (path := _file_like(value)) is not None:
                out[name] = {"file": str(path), "sha256": file_sha256(path)}
        except Exception as exc:  # reported where the estimator is built
            out[name] = f"unresolved: {type(exc).__name__}: {exc}"
    return out


def estimator_identity(entry: Any, est: Any) -> dict[str, Any]:
    """Everything an estimator's output depends on except the stream (for the cache key).

    Parameters
    ----------
    entry : study.tasks.EstimatorEntry
        The estimator's entry (name, class, parameters).
    est : Estimator
        An instance built from ``entry``.

    Returns
    -------
    dict
        JSON-able; its digest is part of each estimate's cache key.
    """
    from study.cache import NOT_SIMULATOR, source_hash
    from study.tasks import estimator_provenance

    cls = entry.cls
    get_params = getattr(est, "get_params", None)
    params = get_params() if callable(get_params) else dict(entry.params)
    ident: dict[str, Any] = {
        "name": entry.name, "class": f"{cls.__module__}.{cls.__qualname__}",
        "params": params, "resolved": resolved_contents(params),
        "source": source_hash(cls.__module__),
        # The estimators' parameter layer lives in vehicle (parameter types, tyre
        # characteristics): an edit there changes model-based estimates.
        "vehicle_source": source_hash("vehicle", NOT_SIMULATOR),
        "provenance": estimator_provenance(est)}
    hook = getattr(est, IDENTITY_HOOK, None)
    if callable(hook):
        try:
            ident["identity"] = dict(hook())
        except Exception as exc:  # the estimator then fails in its cells with the message
            ident["identity"] = f"identity() failed: {type(exc).__name__}: {exc}"
    return ident
