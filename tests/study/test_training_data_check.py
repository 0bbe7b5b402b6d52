"""The report flags a learned estimator trained on other data than the study would produce."""

from __future__ import annotations

import json

import pytest

from study import cache as cache_mod
from study.runner import check_training_data
from vehicle.dataset import dataset_hash
from vehicle.grids import grid
from vehicle.simulate import simulate


def test_training_hash_checked_and_cached(tiny_study, tmp_path):
    cache = cache_mod.StudyCache(tmp_path / "cache")
    ds = simulate(grid("smoke"), vehicle=tiny_study.vehicle, sensors=tiny_study.sensors,
                  workers=1)
    expected = dataset_hash(ds)
    info = {
        "good": {"provenance": {"training_dataset_hash": expected}},
        "stale": {"provenance": {"training_dataset_hash": "0" * 64}},
        "classical": {"provenance": {}},
    }
    out = check_training_data(tiny_study, cache, info, grid_name="smoke", workers=1)
    assert out["grid_hash"] == expected
    assert out["estimators"] == {
        "good": {"trained_on": expected, "matches": True, "by": "hash", "detail": ""},
        "stale": {"trained_on": "0" * 64, "matches": False, "by": "hash", "detail": ""},
    }
    # The grid's hash and fingerprint are cached: a second check reads them.
    files = list((cache.root / "training-hashes").glob("*.json"))
    ref = json.loads(files[0].read_text())
    assert len(files) == 1 and ref["hash"] == expected
    files[0].write_text(json.dumps({**ref, "hash": "f" * 64}))
    again = check_training_data(tiny_study, cache, info, grid_name="smoke", workers=1)
    assert again["grid_hash"] == "f" * 64


def test_fingerprint_matches_across_last_digit_noise_and_catches_other_data(tiny_study,
                                                                            tmp_path):
    import numpy as np

    from study.fingerprint import data_fingerprint

    cache = cache_mod.StudyCache(tmp_path / "cache")
    ds = simulate(grid("smoke"), vehicle=tiny_study.vehicle, sensors=tiny_study.sensors,
                  workers=1)
    # What another CPU gives: every float off in its last digits (relative 1e-15).
    noisy = ds.samples.copy()
    rng = np.random.default_rng(0)
    for c in noisy.columns:
        if noisy[c].dtype.kind == "f":
            noisy[c] = noisy[c] * (1 + 1e-15 * rng.standard_normal(len(noisy)))
    other_machine = data_fingerprint(noisy, n_runs=len(ds.runs))
    assert dataset_hash(ds) != dataset_hash(type(ds)(runs=ds.runs, samples=noisy,
                                                     attrs=ds.attrs))
    # Other data: the same grid with every lateral acceleration 2 % larger.
    scaled = ds.samples.copy()
    scaled["ay"] = scaled["ay"] * 1.02
    other_data = data_fingerprint(scaled, n_runs=len(ds.runs))
    info = {"same": {"provenance": {"training_dataset_hash": "1" * 64,
                                    "training_data_fingerprint": other_machine}},
            "other": {"provenance": {"training_data_fingerprint": other_data}}}
    out = check_training_data(tiny_study, cache, info, grid_name="smoke", workers=1)
    assert out["estimators"]["same"] == {"trained_on": "1" * 64, "matches": True,
                                         "by": "fingerprint", "detail": ""}
    bad = out["estimators"]["other"]
    assert not bad["matches"] and bad["detail"].startswith("ay ")


def test_a_hash_named_by_a_matching_fingerprint_is_the_grid(tiny_study, tmp_path):
    """On another machine the grid's hash differs from the one a checkpoint recorded. When a
    checkpoint with that hash has a fingerprint matching the grid, every checkpoint naming the
    same hash, or joining it with other data, was trained on the grid (the shipped ffn, gru,
    tcn, tdnn, hybrid were reported "DIFFERS" beside a matching lstm of the same hash)."""
    from study.fingerprint import data_fingerprint

    cache = cache_mod.StudyCache(tmp_path / "cache")
    ds = simulate(grid("smoke"), vehicle=tiny_study.vehicle, sensors=tiny_study.sensors,
                  workers=1)
    there = "2" * 64  # the grid's hash on the machine the checkpoints were trained on
    fp = data_fingerprint(ds.samples, n_runs=len(ds.runs))
    joined = [{"what": "grid", "hash": there, "n_runs": 2},
              {"what": "library", "hash": "3" * 64, "n_runs": 9}]
    info = {"with_fp": {"provenance": {"training_dataset_hash": there,
                                       "training_data_fingerprint": fp}},
            "hash_only": {"provenance": {"training_dataset_hash": there}},
            "joined": {"provenance": {"training_dataset_hash": "4" * 64,
                                      "training_sources": joined}},
            "elsewhere": {"provenance": {"training_dataset_hash": "5" * 64}}}
    out = check_training_data(tiny_study, cache, info, grid_name="smoke", workers=1)["estimators"]
    assert out["with_fp"]["matches"] and out["with_fp"]["by"] == "fingerprint"
    assert out["hash_only"] == {"trained_on": there, "matches": True,
                                "by": "hash of with_fp's data (its fingerprint matches)",
                                "detail": ""}
    assert out["joined"]["matches"] and out["joined"]["by"].startswith("source hash of with_fp")
    assert not out["elsewhere"]["matches"]
    # Without the fingerprinted checkpoint the same hash is not the grid here.
    del info["with_fp"]
    again = check_training_data(tiny_study, cache, info, grid_name="smoke", workers=1)
    assert not again["estimators"]["hash_only"]["matches"]


@pytest.mark.slow
def test_shipped_checkpoints_match_the_training_grid_simulated_here():
    # What a fresh clone's `study run` reports: the shipped fingerprint against this machine.
    from estimators.lstm.checkpoint import read_metadata
    from study.fingerprint import CHECKPOINT_KEY, compare_fingerprints, data_fingerprint

    shipped = {n: read_metadata(n)[CHECKPOINT_KEY] for n in ("lstm", "lstm5")}
    # Both were trained on the reference grid (possibly retrained at different times): each
    # must match that grid simulated here.
    gens = {(g["grid"], g["vehicle"], g["sensors"]) for g in
            (fp["generator"] for fp in shipped.values())}
    assert gens == {("train", "sedan_d", "default")}
    ds = simulate(grid("train"), vehicle="sedan_d", sensors="default")
    now = data_fingerprint(ds.samples, n_runs=len(ds.runs))
    for name, fp in shipped.items():
        ok, detail = compare_fingerprints(fp, now)
        assert ok, f"{name}: {detail}"


def test_no_learned_estimator_no_check(tiny_study, tmp_path):
    cache = cache_mod.StudyCache(tmp_path / "cache")
    assert check_training_data(tiny_study, cache, {"ekf": {"provenance": {}}}) == {}
    assert not (cache.root / "training-hashes").exists()


def test_report_shows_the_verdict():
    from types import SimpleNamespace

    from study.report import provenance_section

    result = SimpleNamespace(stats={}, provenance={"training_data": {
        "grid": "train", "grid_hash": "a" * 64,
        "estimators": {"lstm": {"trained_on": "a" * 64, "matches": True,
                                "by": "fingerprint", "detail": ""},
                       "lstm5": {"trained_on": "b" * 64, "matches": False}}}})
    text = provenance_section(result)
    assert ("- lstm: trained on `aaaaaaaaaaaaaaaa…`, matches (training-data fingerprint within "
            "tolerance)") in text
    assert "- lstm5: trained on `bbbbbbbbbbbbbbbb…`, **DIFFERS" in text


def test_joined_training_sources_match_when_the_grid_is_one_of_them(tiny_study, tmp_path):
    """A checkpoint trained on the grid joined with other data (e.g. `study train --learned
    hybrid_ekf_lib --data jturn --data sedan_train`) matches through its source's hash and says
    what else it learned from; one trained on other datasets only does not match."""
    cache = cache_mod.StudyCache(tmp_path / "cache")
    ds = simulate(grid("smoke"), vehicle=tiny_study.vehicle, sensors=tiny_study.sensors,
                  workers=1)
    grid_hash = dataset_hash(ds)
    joined = [{"hash": grid_hash, "n_runs": 2, "what": "smoke"},
              {"hash": "2" * 64, "n_runs": 200, "what": "sedan_train"}]
    info = {"joined": {"provenance": {"training_dataset_hash": "3" * 64,
                                      "training_sources": joined}},
            "fleet": {"provenance": {"training_dataset_hash": "4" * 64,
                                     "training_sources": joined[1:] * 2}}}
    out = check_training_data(tiny_study, cache, info, grid_name="smoke", workers=1)
    j, f = out["estimators"]["joined"], out["estimators"]["fleet"]
    assert j["matches"] and j["by"] == "source hash" and "sedan_train (200 runs)" in j["detail"]
    assert not f["matches"] and "none of its 2 training datasets" in f["detail"]
