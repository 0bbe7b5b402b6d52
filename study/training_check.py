"""Whether a learned estimator was trained on the data this study would train it on.

The reference training grid is simulated with the study's vehicle and sensors; its fingerprint
(:mod:`study.fingerprint`) is compared with the one in the checkpoint, within a tolerance.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from estimators.lstm.checkpoint import read_metadata
from study import cache as cache_mod
from study.config import Study
from study.fingerprint import CHECKPOINT_KEY, compare_fingerprints, data_fingerprint
from vehicle.dataset import dataset_hash
from vehicle.grids import grid
from vehicle.params import load_vehicle
from vehicle.sensors import load_sensor_spec
from vehicle.simulate import DEFAULT_DT_S, simulate


def _training_fingerprint(prov: Mapping[str, Any]) -> dict[str, Any] | None:
    """A learned estimator's training-data fingerprint: from its ``info()``, else from the
    JSON of the checkpoint it names."""
    fp = prov.get(CHECKPOINT_KEY)
    if isinstance(fp, Mapping):
        return dict(fp)
    ref = prov.get("checkpoint")
    if not ref:
        return None
    try:
        fp = read_metadata(ref).get(CHECKPOINT_KEY)
    except Exception:  # another kind of checkpoint, or torch-free install: no fingerprint
        return None
    return dict(fp) if isinstance(fp, Mapping) else None


def training_grid_reference(study: Study, cache: cache_mod.StudyCache, grid_name: str = "train",
                            *, workers: int | None = None) -> dict[str, Any]:
    """Hash and fingerprint of the training grid simulated now with the study's vehicle and
    sensors (cached by the grid's dataset key: only these, not the data).

    Returns
    -------
    dict
        ``grid``, ``hash`` (bit-exact, this machine), ``fingerprint``
        (:func:`study.fingerprint.data_fingerprint`).
    """
    import json

    vp, spec = load_vehicle(study.vehicle), load_sensor_spec(study.sensors)
    scenarios = grid(grid_name)
    key = cache_mod.dataset_key(scenarios, vp, spec, DEFAULT_DT_S)
    path = cache.root / "training-hashes" / f"{key}.json"
    try:
        ref = json.loads(path.read_text())
        if {"hash", "fingerprint"} <= set(ref):
            return ref
    except (OSError, ValueError):  # absent or damaged: recomputed
        pass
    ds = simulate(scenarios, vehicle=vp, sensors=spec, workers=workers)
    ref = {"grid": grid_name, "hash": dataset_hash(ds),
           "fingerprint": data_fingerprint(ds.samples, n_runs=len(ds.runs), generator={
               "grid": grid_name, "vehicle": study.vehicle, "sensors": study.sensors})}
    cache_mod.write_text_atomic(json.dumps(ref), path)
    return ref


def check_training_data(study: Study, cache: cache_mod.StudyCache,
                        estimator_info: Mapping[str, Any], *, grid_name: str = "train",
                        workers: int | None = None) -> dict[str, Any]:
    """Compare each learned estimator's training data with what this study would train on.

    A learned estimator reports its training data: a fingerprint (column statistics, in its
    checkpoint's JSON or its ``info()``) and the bit-exact ``training_dataset_hash``. The
    reference training grid (``grid_name``) is simulated with this study's vehicle, sensors
    and the current simulator; the fingerprints are compared with a tolerance
    (:func:`study.fingerprint.compare_fingerprints`), so the verdict holds across machines
    whose floating-point results differ in the last digits. Without a fingerprint the hashes
    are compared: with the grid's hash here, and with the hash recorded by a checkpoint whose
    fingerprint matches the grid (the same data, hashed on the machine it was trained on).

    Returns
    -------
    dict
        Empty when no estimator reports its training data; else ``grid``, ``grid_hash`` and,
        per estimator, ``{"trained_on": hash, "matches": bool, "by": "fingerprint", "hash",
        "hash of NAME's data (…)" or "source …", "detail": the largest difference, if
        any}``.
    """
    learned = {}
    for name, info in estimator_info.items():
        prov = info.get("provenance") if isinstance(info, Mapping) else None
        if not isinstance(prov, Mapping):
            continue
        fp = _training_fingerprint(prov)
        if fp is not None or prov.get("training_dataset_hash"):
            learned[name] = (str(prov.get("training_dataset_hash") or ""), fp)
    if not learned:
        return {}
    ref = training_grid_reference(study, cache, grid_name, workers=workers)
    out: dict[str, Any] = {"grid": grid_name, "grid_hash": ref["hash"], "estimators": {}}
    sources_of = {name: (estimator_info[name].get("provenance") or {}).get("training_sources")
                  or [] for name in learned}
    # A bit-exact hash names the data only on the machine that computed it. A checkpoint that
    # records a single dataset's hash and a fingerprint matching the grid says that hash is the
    # grid's, on the machine it was trained on: others naming the same hash were trained on it.
    grid_hashes = {ref["hash"]: ""}
    for name, (h, fp) in sorted(learned.items()):
        if h and fp is not None and len(sources_of[name]) <= 1 \
                and compare_fingerprints(fp, ref["fingerprint"])[0]:
            grid_hashes.setdefault(h, name)

    def by_hash(h: str) -> str:
        via = grid_hashes.get(h)
        return "hash" if via == "" else f"hash of {via}'s data (its fingerprint matches)"

    for name, (h, fp) in learned.items():
        sources = sources_of[name]
        if len(sources) > 1:  # trained on several datasets joined: is the grid one of them?
            hit = [s for s in sources if s.get("hash") in grid_hashes]
            others = ", ".join(f"{s.get('what')} ({s.get('n_runs')} runs)" for s in sources
                               if s not in hit)
            out["estimators"][name] = {
                "trained_on": h, "matches": bool(hit),
                "by": "source " + by_hash(hit[0]["hash"]) if hit else "source hash",
                "detail": (f"the grid is one of its {len(sources)} joined training datasets; "
                           f"also {others}") if hit else
                          f"none of its {len(sources)} training datasets is the grid"}
            continue
        if fp is not None:
            ok, detail = compare_fingerprints(fp, ref["fingerprint"])
            out["estimators"][name] = {"trained_on": h, "matches": ok, "by": "fingerprint",
                                       "detail": detail}
        else:
            out["estimators"][name] = {"trained_on": h, "matches": h in grid_hashes,
                                       "by": by_hash(h) if h in grid_hashes else "hash",
                                       "detail": ""}
    return out
