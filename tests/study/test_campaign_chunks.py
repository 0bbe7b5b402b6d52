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
        assert len(c.records) <= 12
        # The memory bound is on what the batch integrates: records x its longest record.
        assert c.padded_s <= limit or len(c.records) == 1
        assert c.vehicles == tuple(dict.fromkeys(r.vehicle for r in c.records))
        assert sorted(i for v in c.vehicles for i in c.run_ids(v)) == list(range(len(c.records)))
    # The cars are cut together, longest first: no record waits in a batch for a longer one
    # that a later chunk could have taken, and chunks hold records of both cars.
    lengths = [r.scenario.record_duration_s for r in flat]
    assert lengths == sorted(lengths, reverse=True)
    assert any(len(c.vehicles) == 2 for c in chunks)
    # Unbounded, the records make the chunks the cost model asks for: never more padded
    # seconds than records x the longest record of all, and fewer chunks than cut per car.
    one = plan_chunks(recs, max_simulated_s=1e9, max_records=10_000)
    assert sum(c.padded_s for c in one) <= len(recs) * max(durations.values())
    per_car = sum(len(plan_chunks([r for r in recs if r.vehicle == v], max_simulated_s=1e9,
                                  max_records=10_000)) for v in ("sedan_d", "suv"))
    assert sum(c.cost for c in one) < sum(
        c.cost for v in ("sedan_d", "suv")
        for c in plan_chunks([r for r in recs if r.vehicle == v], max_simulated_s=1e9,
                             max_records=10_000))
    assert len(one) < per_car


def test_balance_cuts_a_chunk_only_where_the_modelled_campaign_gets_shorter():
    from study.campaign_chunks import (
        ESTIMATE_COST_PER_S,
        STEP_COST_RUNS,
        _balanced,
        _least_cost_cuts,
        _makespan,
    )

    def work(d, spans):
        return [d[i] * (STEP_COST_RUNS + j - i) + ESTIMATE_COST_PER_S * sum(d[i:j])
                for i, j in spans]

    # 200 records of 10 s: one chunk is the least cost, but on two workers one of them
    # would wait the whole campaign; two halves cost a third more and finish in 61 %.
    d = [10.0] * 200
    one = _least_cost_cuts(d, 1e9, 512)
    assert one == [(0, 200)]
    two = _balanced(d, one, 2)
    assert two == [(0, 100), (100, 200)]
    assert _makespan(work(d, two), 2) < 0.65 * _makespan(work(d, one), 2)
    # Four short records: a cut would save 2 % of the makespan for 90 % more work: not taken.
    d = [60.0, 40.0, 30.0, 20.0]
    assert _balanced(d, _least_cost_cuts(d, 1e9, 512), 2) == [(0, 4)]
    # On the campaign's records: every record once, sorted, and never a worse objective.
    recs = draw_records(CampaignSpec(n_records=300, seed=3))
    for workers in (2, 4):
        base = plan_chunks(recs)
        bal = plan_chunks(recs, workers=workers)
        assert [r.index for c in bal for r in c.records] == [r.index for c in base
                                                             for r in c.records]

        def objective(chunks, workers=workers):
            w = [c.work for c in chunks]
            return _makespan(w, workers) + sum(w) / workers

        assert objective(bal) <= objective(base)
        assert len(bal) >= len(base)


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
    with pytest.raises(ValueError, match="workers"):
        plan_chunks(recs, workers=0)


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


#: Padded seconds per chunk that cut _campaign's four records (12, 12, 8.3 and 7.9 s long,
#: hatchback, sedan_d, sedan_d, hatchback by length) into two chunks of both cars each.
TWO_CHUNKS_S = 24.0


@pytest.fixture(scope="module")
def cross_car(tmp_path_factory):
    """The four records (two cars) in two chunks, each holding records of both cars."""
    out = tmp_path_factory.mktemp("chunks") / "big"
    return run_campaign(_campaign(), out, estimators=NAMES, workers=2,
                        chunk_simulated_s=TWO_CHUNKS_S), out


def _part_estimates(out, vehicle: str) -> pd.DataFrame:
    est = pd.read_parquet(out / "parts" / vehicle / "estimates.parquet")
    return est.sort_values(["estimator", "cell", "t"]).reset_index(drop=True)


@pytest.mark.slow
def test_two_chunkings_give_identical_per_record_results(cross_car, tmp_path):
    big, big_out = cross_car
    # One record per chunk against chunks of both cars: every record batched with a run of
    # the other car in one, alone in the other, its fault applied in either, and estimated
    # with its own car's estimator entries in both.
    small = run_campaign(_campaign(), tmp_path / "small", estimators=NAMES, workers=2,
                         chunk_simulated_s=1.0)
    assert big.stats["chunks"] == 2 and small.stats["chunks"] == 4
    a, b = _accuracy(big), _accuracy(small)
    assert len(a) >= 4 * len(NAMES) * 5 and set(a["cell"]) == set(big.records["cell"])
    pd.testing.assert_frame_equal(a, b)
    pd.testing.assert_frame_equal(_unreasonable(big), _unreasonable(small))
    pd.testing.assert_frame_equal(big.failures, small.failures)
    assert (big.records["fault"] != "none").any() and (big.records["fault"] == "none").any()
    # The part folders hold each car's own records' estimates, however they were chunked.
    for vehicle in ("sedan_d", "hatchback"):
        cells = set(big.records.loc[big.records["vehicle"] == vehicle, "cell"])
        est = _part_estimates(tmp_path / "small", vehicle)
        assert set(est["estimator"]) == set(NAMES) and set(est["cell"]) == cells
        pd.testing.assert_frame_equal(est, _part_estimates(big_out, vehicle))
        m = pd.read_csv(big_out / "parts" / vehicle / "metrics.csv")
        assert set(m["cell"]) == cells


def test_cross_car_chunk_uses_each_records_own_vehicle_file(cross_car):
    # The EKF reads its vehicle file: a record of the chunk of both cars, estimated again
    # here from the cached dataset with its own car's entry, gives the part folder's
    # estimates; the other car's entry gives other numbers.
    from study.campaign_chunks import run_slices
    from study.campaign_draw import cell_name
    from study.outdir import MANIFEST
    from study.tasks import estimate_streams, select_estimators
    from vehicle.channels import SENSOR_NAMES
    from vehicle.dataset import load_dataset

    big, out = cross_car
    chunks = plan_chunks(draw_records(_campaign().spec), max_simulated_s=TWO_CHUNKS_S,
                         workers=2)
    assert [set(c.vehicles) for c in chunks] == [{"sedan_d", "hatchback"}] * 2
    chunk = chunks[0]
    (ds,) = [d for d in map(load_dataset, (out / ".cache" / "datasets").glob("*/"))
             if list(d.runs["seed"]) == [r.scenario.seed for r in chunk.records]]
    slices = run_slices(ds.samples, len(chunk.records))
    i = chunk.run_ids("sedan_d")[0]
    stream = ds.samples.iloc[slices[i]][["t", *SENSOR_NAMES]]
    part = _part_estimates(out, "sedan_d")
    mine = part[(part["estimator"] == "ekf") & (part["cell"] == cell_name(chunk.records[i]))]
    vy = {}
    for vehicle in ("sedan_d", "hatchback"):
        (entry,), _ = select_estimators(["ekf"], None, channels=SENSOR_NAMES,
                                        study_defaults={"vehicle": vehicle,
                                                        "sensor_spec": _campaign().spec.sensors})
        (res,) = estimate_streams(entry, [stream])
        vy[vehicle] = res["frame"]["vy"].to_numpy()
    np.testing.assert_array_equal(vy["sedan_d"], mine["vy"].to_numpy())
    assert np.max(np.abs(vy["hatchback"] - vy["sedan_d"])) > 1e-3
    # Each part's manifest lists its own car's records, in record order.
    import json

    for vehicle in ("sedan_d", "hatchback"):
        manifest = json.loads((out / "parts" / vehicle / MANIFEST).read_text())
        assert manifest["cells"] == list(
            big.records.loc[big.records["vehicle"] == vehicle, "cell"])


def test_resume_recomputes_only_what_is_missing_or_damaged(cross_car, tmp_path):
    import shutil

    big, out = cross_car
    cache = tmp_path / "cache"
    shutil.copytree(out / ".cache", cache)
    import json

    import pyarrow.parquet as pq

    from vehicle.dataset import load_dataset

    chunks = plan_chunks(draw_records(_campaign().spec), max_simulated_s=TWO_CHUNKS_S,
                         workers=2)
    assert [[r.index for r in c.records] for c in chunks] == [[0, 1], [3, 2]]
    datasets = {tuple(load_dataset(d).runs["seed"]): d for d in (cache / "datasets").glob("*/")}
    estimates = list((cache / "estimates").glob("*.parquet"))
    # One entry per estimator, vehicle and chunk: kinematic reads no vehicle file, so its
    # identity is the same for both cars, and still each car's records have their own entry.
    assert len(datasets) == 2 and len(estimates) == 2 * 2 * len(NAMES)
    # Damage the first chunk's dataset (truncated) and the second chunk's kinematic entry of
    # the sedan (record 3), not the hatchback's (record 2).
    target = datasets[tuple(r.scenario.seed for r in chunks[0].records)] / "samples.parquet"
    target.write_bytes(target.read_bytes()[:100])
    meta = {f: json.loads(pq.read_schema(f).metadata[b"study"]) for f in estimates}
    (sedan,) = [f for f, m in meta.items()
                if m["cells"] == ["r00003"] and m["estimator"] == "kinematic"]
    assert [m["cells"] for m in meta.values() if m["estimator"] == "kinematic"].count(
        ["r00002"]) == 1
    sedan.write_bytes(sedan.read_bytes()[:-10])
    again = run_campaign(_campaign(), tmp_path / "again", estimators=NAMES, workers=2,
                         cache_dir=cache, chunk_simulated_s=TWO_CHUNKS_S)
    assert again.stats["simulated"] == 2  # the damaged chunk's records only
    assert len(again.stats["cache_invalid"]) == 2
    pd.testing.assert_frame_equal(_accuracy(big), _accuracy(again))
    pd.testing.assert_frame_equal(_unreasonable(big), _unreasonable(again))


@pytest.mark.slow
def test_an_added_estimator_is_run_on_the_cached_datasets(cross_car, tmp_path):
    big, _ = cross_car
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
