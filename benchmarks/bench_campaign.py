"""Cost of a Monte Carlo campaign: records simulated and estimated per second.

``python benchmarks/bench_campaign.py --records 1000`` draws the shipped ``montecarlo``
campaign's first N records, runs it cold (fresh output folder and cache) with the five
classical estimators on a local Dask cluster, and prints wall time, records/s, simulated
driving time and the extrapolation to 10,000 records. Issue 10's target: 10,000 records of
20 s in <= 30 min on the 2-core machine. The load average before and after is printed: on a
shared machine other jobs' load slows the campaign in proportion.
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


class PhaseTimer:
    """A progress hook that splits the wall time between the campaign's stages.

    The time since the previous progress event is charged to the stage of the event that
    ends it (a group simulated, an estimate done); the time up to an estimate stage's start
    (assembling a vehicle's dataset) to ``other``. Scoring a vehicle's records happens before
    the next vehicle's first group is reported, so it is charged to ``simulate``: the split
    is an upper bound for simulation.
    """

    def __init__(self) -> None:
        self.last = time.perf_counter()
        self.spent: dict[str, float] = {}

    def charge(self, stage: str) -> None:
        """Charge the time since the last event to ``stage``."""
        now = time.perf_counter()
        self.spent[stage] = self.spent.get(stage, 0.0) + now - self.last
        self.last = now

    def start(self, stage: str, total: int) -> None:
        self.charge("other")

    def advance(self, stage: str, n: int = 1) -> None:
        if n:
            self.charge(stage)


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
    timer = PhaseTimer()
    res = run_campaign(camp, out / "run", estimators=args.estimators.split(","),
                       workers=args.workers, progress=timer)
    wall = time.perf_counter() - t0
    timer.charge("report")
    n = res.stats["n_records"]
    print(f"{n} records, {driving_s / 3600:.2f} h of driving ({driving_s / n:.1f} s mean), "
          f"{len(args.estimators.split(','))} estimators: {wall:.0f} s wall, "
          f"{n / wall:.2f} records/s, {driving_s / wall:.0f}x real time")
    print("wall time by stage: " + ", ".join(
        f"{k} {v:.0f} s ({v / wall:.0%})" for k, v in timer.spent.items()))
    per_20s = wall / driving_s * 20.0
    print(f"extrapolated: 10,000 records of 20 s in {per_20s * 10_000 / 60:.0f} min "
          "(target <= 30 min)")
    print("load average after (1, 5, 15 min): " + ", ".join(f"{v:.2f}" for v in os.getloadavg()))
    print(f"report: {out / 'run' / 'report.md'}")


if __name__ == "__main__":
    main()
