"""The report flags a learned estimator trained on other data than the study would produce."""

from __future__ import annotations

import json

from study import cache as cache_mod
from study.runner import check_training_data
from vehicle.dataset import dataset_hash
from vehicle.grids import grid
from vehicle.simulate import simulate


def test_training_hash_checked_and_cached(tiny_study, tmp_path):
    cache = cache_mod.StudyCache(tmp_path / "cache")
    expected = dataset_hash(simulate(grid("smoke"), vehicle=tiny_study.vehicle,
                                     sensors=tiny_study.sensors, workers=1))
    info = {
        "good": {"provenance": {"training_dataset_hash": expected}},
        "stale": {"provenance": {"training_dataset_hash": "0" * 64}},
        "classical": {"provenance": {}},
    }
    out = check_training_data(tiny_study, cache, info, grid_name="smoke", workers=1)
    assert out["grid_hash"] == expected
    assert out["estimators"] == {
        "good": {"trained_on": expected, "matches": True},
        "stale": {"trained_on": "0" * 64, "matches": False},
    }
    # The grid's hash is cached: a second check reads it instead of simulating.
    files = list((cache.root / "training-hashes").glob("*.json"))
    assert len(files) == 1 and json.loads(files[0].read_text())["hash"] == expected
    files[0].write_text(json.dumps({"grid": "smoke", "hash": "f" * 64}))
    again = check_training_data(tiny_study, cache, info, grid_name="smoke", workers=1)
    assert again["grid_hash"] == "f" * 64


def test_no_learned_estimator_no_check(tiny_study, tmp_path):
    cache = cache_mod.StudyCache(tmp_path / "cache")
    assert check_training_data(tiny_study, cache, {"ekf": {"provenance": {}}}) == {}
    assert not (cache.root / "training-hashes").exists()


def test_report_shows_the_verdict():
    from types import SimpleNamespace

    from study.report import provenance_section

    result = SimpleNamespace(stats={}, provenance={"training_data": {
        "grid": "train", "grid_hash": "a" * 64,
        "estimators": {"lstm": {"trained_on": "a" * 64, "matches": True},
                       "lstm5": {"trained_on": "b" * 64, "matches": False}}}})
    text = provenance_section(result, 0.0)
    assert "- lstm: trained on `aaaaaaaaaaaaaaaa…`, matches" in text
    assert "- lstm5: trained on `bbbbbbbbbbbbbbbb…`, **DIFFERS" in text
