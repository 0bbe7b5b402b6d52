"""Campaign chunks (study.campaign_chunks, study.campaign_pipeline): the plan's bounds, results
independent of the chunking, and resuming from a cache with missing or damaged entries."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from study.campaign import Campaign, CampaignSpec, draw_records, run_campaign
from study.campaign_chunks import plan_chunks

NAMES = ["kinematic", "ekf"]


def test_plan_keeps_every_record_once_within_its_bounds():
    recs = draw_records(CampaignSpec(n_records=200, seed=7, vehicles=("sedan_d", "suv")))
    durations = {r.index: r.scenario.record_duration_s for r in recs}
    limit = 8 * np.median(list(durations.values()))
    chunks = plan_chunks(recs, max_simulated_s=limit, max_records=12)
    flat = [r for c in chunks for r in c.records]
    assert sorted(r.index for r in flat) == [r.index for r in recs]
    assert [c.index for c in chunks] == list(range(len(chunks)))
    for c in chunks:
        assert {r.vehicle for r in c.records} == {c.vehicle}
        assert len(c.records) <= 12
        # The memory bound is on what the batch integrates: records x its longest record.
        assert c.padded_s <= limit or len(c.records) == 1
    # Longest first within a vehicle: no record waits in a batch for a longer one that a
    # later chunk could have taken.
    for v in ("sedan_d", "suv"):
        lengths = [r.scenario.record_duration_s for c in chunks if c.vehicle == v
                   for r in c.records]
        assert lengths == sorted(lengths, reverse=True)
    # Unbounded, each vehicle's records make the chunks the cost model asks for: never more
    # padded seconds than records x the longest record of all.
    one = plan_chunks(recs, max_simulated_s=1e9, max_records=10_000)
    assert {c.vehicle for c in one} == {"sedan_d", "suv"}
    assert sum(c.padded_s for c in one) <= len(recs) * max(durations.values())


def test_plan_cuts_at_the_least_total_cost():
    # Against every way of cutting six sorted records of two vehicles' worth of lengths.
    import itertools

    from study.campaign_chunks import STEP_COST_RUNS, _least_cost_cuts

    lengths = [85.0, 41.0, 30.0, 20.0, 12.0, 6.9, 6.9]
    n = len(lengths)

    def cost(spans):
        return sum(lengths[i] * (STEP_COST_RUNS + j - i) for i, j in spans)

    for max_padded in (1e9, 150.0, 60.0):
        allowed = []
        for cuts in itertools.product([False, True], repeat=n - 1):
            edges = [0, *[k + 1 for k, c in enumerate(cuts) if c], n]
            spans = list(itertools.pairwise(edges))
            if all(j - i == 1 or (j - i) * lengths[i] <= max_padded for i, j in spans):
                allowed.append(spans)
        got = _least_cost_cuts(lengths, max_padded, n)
        assert got in allowed
        assert cost(got) == min(cost(s) for s in allowed)


def test_plan_refuses_bad_bounds():
    recs = draw_records(CampaignSpec(n_records=3, seed=1))
    with pytest.raises(ValueError, match="max_simulated_s"):
        plan_chunks(recs, max_simulated_s=0.0)
    with pytest.raises(ValueError, match="max_records"):
        plan_chunks(recs, max_records=0)


def _campaign(n: int = 4) -> Campaign:
    spec = CampaignSpec(n_records=n, seed=20, vehicles=("sedan_d", "hatchback"),
                        manoeuvres=("jturn", "sine"), variants_per_vehicle=2, p_fault=0.5,
                        speed_kmh_min=40, speed_kmh_max=60)
    return Campaign(name="chunks", description="test", spec=spec, estimators=None)


def _accuracy(res) -> pd.DataFrame:
    """Per-record metrics without the compute cost (us_per_step is timed anew each run)."""
    m = res.metrics[res.metrics["metric"] != "us_per_step"]
    return m.sort_values(["estimator", "cell", "metric"]).reset_index(drop=True)


def _unreasonable(res) -> pd.DataFrame:
    return res.unreasonable.sort_values(["estimator", "cell"]).reset_index(drop=True)


@pytest.fixture(scope="module")
def one_chunk_per_vehicle(tmp_path_factory):
    out = tmp_path_factory.mktemp("chunks") / "big"
    return run_campaign(_campaign(), out, estimators=NAMES, workers=2,
                        chunk_simulated_s=1e9), out


@pytest.mark.slow
def test_two_chunkings_give_identical_per_record_results(one_chunk_per_vehicle, tmp_path):
    big, _ = one_chunk_per_vehicle
    # One record per chunk against one chunk per vehicle: every record batched with other
    # runs in one and alone in the other, and its fault applied in either.
    small = run_campaign(_campaign(), tmp_path / "small", estimators=NAMES, workers=2,
                         chunk_simulated_s=1.0)
    assert big.stats["chunks"] == 2 and small.stats["chunks"] == 4
    a, b = _accuracy(big), _accuracy(small)
    assert len(a) >= 4 * len(NAMES) * 5 and set(a["cell"]) == set(big.records["cell"])
    pd.testing.assert_frame_equal(a, b)
    pd.testing.assert_frame_equal(_unreasonable(big), _unreasonable(small))
    assert (big.records["fault"] != "none").any() and (big.records["fault"] == "none").any()
    # The part folders hold every record's estimates, however they were chunked.
    for out in (tmp_path / "small",):
        est = pd.read_parquet(out / "parts" / "sedan_d" / "estimates.parquet")
        assert set(est["estimator"]) == set(NAMES)


def test_resume_recomputes_only_what_is_missing_or_damaged(one_chunk_per_vehicle, tmp_path):
    import shutil

    big, out = one_chunk_per_vehicle
    cache = tmp_path / "cache"
    shutil.copytree(out / ".cache", cache)
    import json

    import pyarrow.parquet as pq

    datasets = {json.loads((d / "dataset.json").read_text())["vehicle"]: d
                for d in (cache / "datasets").glob("*/")}
    estimates = list((cache / "estimates").glob("*.parquet"))
    assert sorted(datasets) == ["hatchback", "sedan_d"] and len(estimates) == 2 * len(NAMES)
    # Damage the hatchback chunk's dataset (truncated) and one of the sedan chunk's estimate
    # entries (the sedan's records are the campaign's records 1 and 3, see _campaign).
    target = datasets["hatchback"] / "samples.parquet"
    target.write_bytes(target.read_bytes()[:100])
    sedan = [f for f in estimates if json.loads(pq.read_schema(f).metadata[b"study"])["cells"]
             == ["r00001", "r00003"]]
    assert len(sedan) == len(NAMES)
    sedan[0].write_bytes(sedan[0].read_bytes()[:-10])
    again = run_campaign(_campaign(), tmp_path / "again", estimators=NAMES, workers=2,
                         cache_dir=cache, chunk_simulated_s=1e9)
    assert again.stats["simulated"] == 2  # the damaged chunk's records only
    assert len(again.stats["cache_invalid"]) == 2
    pd.testing.assert_frame_equal(_accuracy(big), _accuracy(again))
    pd.testing.assert_frame_equal(_unreasonable(big), _unreasonable(again))


@pytest.mark.slow
def test_an_added_estimator_is_run_on_the_cached_datasets(one_chunk_per_vehicle, tmp_path):
    big, _ = one_chunk_per_vehicle
    cache = tmp_path / "cache"
    # First one estimator, then both, one record per chunk (more chunks than one worker's
    # window of three): the second run simulates nothing and estimates only the estimator
    # that is missing, with the numbers of the run that did all at once in other chunks.
    first = run_campaign(_campaign(), tmp_path / "first", estimators=NAMES[:1], workers=1,
                         cache_dir=cache, chunk_simulated_s=1.0)
    both = run_campaign(_campaign(), tmp_path / "both", estimators=NAMES, workers=1,
                        cache_dir=cache, chunk_simulated_s=1.0)
    assert first.stats["simulated"] == 4 and both.stats["simulated"] == 0
    assert both.stats["chunks"] == 4
    pd.testing.assert_frame_equal(_accuracy(big), _accuracy(both))
    assert set(first.metrics["estimator"]) == {NAMES[0]}
    # One estimate entry per estimator and chunk, nothing else.
    assert len(list((cache / "estimates").glob("*.parquet"))) == 4 * len(NAMES)
