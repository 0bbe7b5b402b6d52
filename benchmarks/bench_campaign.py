"""Cost of a Monte Carlo campaign: records simulated and estimated per second.

``python benchmarks/bench_campaign.py --records 1000`` draws the shipped ``montecarlo``
campaign's first N records, runs it cold (fresh output folder and cache) with the five
classical estimators on a local Dask cluster, and prints wall time, records/s, simulated
driving time and the extrapolation to 10,000 records. Issue 10's target: 10,000 records of
20 s in <= 30 min on the 2-core machine. The load average before and after is printed: on a
shared machine other jobs' load slows the campaign in proportion.

The split by stage comes from the pipeline's own clocks (``stats["stage_s"]`` of
:func:`study.campaign.run_campaign`): each chunk's task times its simulation and its
estimation on the worker (they overlap across workers, so they are set against the workers'
capacity, workers x the task loop's wall time), and the client times its cache reads and
writes, scoring, per-chunk outputs and the report. Worker times are wall times: on a loaded
machine they include time lost to other processes. The per-sample cost of each estimator's
``run`` is the median of its ``us_per_step`` metric over the records.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from importlib import resources
from pathlib import Path

CLASSICAL = ("kinematic", "luenberger", "sliding_mode", "ekf", "ukf")


def stage_lines(stats: dict, wall: float, n_records: int) -> list[str]:
    """The campaign's time by stage, as the pipeline measured it (``stats["stage_s"]``).

    Simulation and estimation overlap (one worker estimates a chunk while another simulates
    the next), so their times are each worker's own, summed over workers, and set against
    the workers' capacity (``workers`` x the wall time of the task loop); the client's stages
    (cache reads and writes, scoring, the per-chunk outputs, the report) run in this process,
    on the same cores.
    """
    st = stats["stage_s"]
    workers, loop = st["workers"], st["tasks_wall"]
    busy = st["simulate_workers"] + st["estimate_workers"]
    capacity = workers * loop
    lines = [f"workers: {workers}, task loop {loop:.0f} s wall ({stats['chunks']} chunks); "
             f"workers busy {busy:.0f} s of {capacity:.0f} s ({busy / max(capacity, 1e-9):.0%}):"
             f" simulate {st['simulate_workers']:.0f} s, estimate {st['estimate_workers']:.0f}"
             f" s ({st['estimate_workers'] / max(n_records, 1) * 1e3:.0f} ms per record)"]
    client = {k: st[k] for k in ("cache_read", "cache_write", "score", "outputs", "report")}
    lines.append("client (this process): " + ", ".join(
        f"{k} {v:.1f} s" for k, v in client.items()) + f"; other {wall - loop - st['report']:.1f}"
        " s (set-up, cluster start and stop)")
    return lines


def modelled_wall_s(camp, stats: dict, wall: float, recs, n_big: int) -> float:
    """Wall time of the campaign's first ``n_big`` records, scaled from this run by the plan.

    A batch costs its longest record x (the per-step cost + its runs)
    (:attr:`study.campaign_chunks.Chunk.cost`): a larger campaign fills its chunks better, so
    its simulation costs less per record than this run's, and a linear extrapolation
    overstates it. This run's worker time per unit of plan cost (simulation) and per sample
    (estimation) is applied to the larger campaign's plan; the wall time is scaled by the
    workers' time (the client and the set-up are assumed to scale alike).
    """
    import dataclasses

    from study.campaign import draw_records
    from study.campaign_chunks import plan_chunks

    st = stats["stage_s"]
    chunk_s = stats.get("chunk_simulated_s")
    kw = {"max_simulated_s": chunk_s} if chunk_s else {}
    kw["workers"] = int(stats.get("plan_workers", 1))  # the plan run_campaign made
    small = sum(c.cost for c in plan_chunks(recs, **kw))
    big_recs = draw_records(dataclasses.replace(camp.spec, n_records=n_big))
    big = sum(c.cost for c in plan_chunks(big_recs, **kw))
    samples = sum(r.scenario.record_duration_s for r in recs)
    big_samples = sum(r.scenario.record_duration_s for r in big_recs)
    busy = st["simulate_workers"] + st["estimate_workers"]
    busy_big = (st["simulate_workers"] * big / small
                + st["estimate_workers"] * big_samples / samples)
    return wall * busy_big / busy


def main() -> None:
    from study.campaign import draw_records, load_campaign, run_campaign

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--estimators", default=",".join(CLASSICAL))
    ap.add_argument("--out", default=None, help="output folder (default: a temporary one)")
    args = ap.parse_args()

    camp = load_campaign(resources.files("study.studies") / "montecarlo.toml")
    camp = dataclasses.replace(camp, spec=dataclasses.replace(camp.spec,
                                                              n_records=args.records))
    recs = draw_records(camp.spec)
    driving_s = sum(r.scenario.record_duration_s for r in recs)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_campaign_"))
    print("load average before (1, 5, 15 min): " + ", ".join(f"{v:.2f}" for v in os.getloadavg()))
    t0 = time.perf_counter()
    res = run_campaign(camp, out / "run", estimators=args.estimators.split(","),
                       workers=args.workers)
    wall = time.perf_counter() - t0
    n = res.stats["n_records"]
    print(f"{n} records, {driving_s / 3600:.2f} h of driving ({driving_s / n:.1f} s mean), "
          f"{len(args.estimators.split(','))} estimators: {wall:.0f} s wall, "
          f"{n / wall:.2f} records/s, {driving_s / wall:.0f}x real time")
    for line in stage_lines(res.stats, wall, n):
        print(line)
    us = res.metrics[res.metrics["metric"] == "us_per_step"].groupby("estimator")["value"]
    print("run() per sample, median over records [us]: " + ", ".join(
        f"{k} {v:.2f}" for k, v in us.median().items()) + f" (sum {us.median().sum():.1f})")
    per_20s = wall / driving_s * 20.0
    print(f"extrapolated: 10,000 records of 20 s in {per_20s * 10_000 / 60:.0f} min "
          "(target <= 30 min; linear in driving time)")
    big = modelled_wall_s(camp, res.stats, wall, recs, 10_000)
    print(f"modelled by the chunk plan: the campaign's first 10,000 records in {big / 60:.0f} "
          "min (see modelled_wall_s)")
    print("load average after (1, 5, 15 min): " + ", ".join(f"{v:.2f}" for v in os.getloadavg()))
    print(f"report: {out / 'run' / 'report.md'}")


if __name__ == "__main__":
    main()
