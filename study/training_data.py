"""Training and validation datasets for the learned estimators, drawn from the scenario library.

A *data campaign* is a campaign file (:mod:`study.campaign_draw`: vehicles of the fleet,
manoeuvres, speed and friction ranges, roads, truth perturbations, fault classes, a seed) whose
records are simulated and written as one dataset folder per vehicle (the data contract,
:func:`vehicle.dataset.save_dataset`), instead of being scored. The shipped ones live in
``study/datasets``:

- ``fleet_train.toml`` -- domain randomization for the portable estimators: the six fleet
  vehicles with perturbed variants, every library manoeuvre but the DLC, 20-120 km/h, friction
  0.3-1.0, banked/graded roads, split friction and friction steps, sensor faults;
- ``sedan_train.toml`` -- the reference vehicle only (nominal), the same manoeuvres: what a
  hybrid for the reference study may learn from besides the J-turn grid;
- ``sedan_val.toml`` / ``fleet_val.toml`` -- the *selection* sets: sine with dwell, slalom,
  random steer and step steer at 60-90 km/h on dry and wet roads (friction 0.5-1.0), nominal
  vehicles, no faults, their own seed; never the DLC, so the DLC of the reference study stays a
  held-out test.

Command line: ``python -m study.training_data study/datasets/fleet_train.toml --out DIR``
writes ``DIR/VEHICLE`` for each vehicle of the campaign.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from study import cache as cache_mod
from study.campaign import _concat, simulate_group
from study.campaign_draw import draw_records, fault_classes, load_campaign, variant_perturbations
from vehicle.config import to_mapping
from vehicle.dataset import save_dataset
from vehicle.errors import ArgumentParser, guarded_main
from vehicle.params import load_vehicle
from vehicle.perturb import perturb
from vehicle.sensors import load_sensor_spec

#: Folder of the shipped data campaigns (``NAME.toml``).
DATASETS_DIR = Path(__file__).parent / "datasets"


def data_campaign_path(ref: str | Path) -> Path:
    """A shipped data campaign's file from its name, or ``ref`` itself if it is a path."""
    path = Path(ref)
    if path.suffix:
        return path
    shipped = DATASETS_DIR / f"{ref}.toml"
    if not shipped.is_file():
        known = sorted(p.stem for p in DATASETS_DIR.glob("*.toml"))
        raise FileNotFoundError(f"data campaign {str(ref)!r} not found; shipped: {known}")
    return shipped


def simulate_data_campaign(ref: str | Path, out: str | Path, *, workers: int | None = 1,
                           log: Any = None) -> dict[str, Path]:
    """Simulate a data campaign; write one dataset folder per vehicle.

    Parameters
    ----------
    ref : str or path
        Shipped campaign name (``study/datasets/NAME.toml``) or a campaign file.
    out : path
        Parent folder; ``out/VEHICLE`` is written (replaced if it is a dataset already).
    workers : int, optional
        Simulation processes (1: in this process).
    log : callable, optional
        ``log(str)`` per vehicle.

    Returns
    -------
    dict
        Vehicle name -> dataset folder. Each dataset's ``runs.parquet`` carries the record
        index, the truth variant and the fault class of every run; its attributes the campaign
        file and seed.
    """
    path = data_campaign_path(ref)
    campaign = load_campaign(path)
    spec = campaign.spec
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache = cache_mod.StudyCache(out / ".cache")
    records = draw_records(spec)
    faults = fault_classes(spec.faults_from) if spec.p_fault > 0 else {}
    sensors = load_sensor_spec(spec.sensors)
    by_vehicle: dict[str, list] = {}
    for r in records:
        by_vehicle.setdefault(r.vehicle, []).append(r)
    written = {}
    for vehicle, recs in by_vehicle.items():
        t0 = time.perf_counter()
        nominal = load_vehicle(vehicle)
        perts = variant_perturbations(spec, vehicle)
        parts = []
        for variant in sorted({r.variant for r in recs}):
            group = [r for r in recs if r.variant == variant]
            ds, _ = simulate_group(group, perturb(nominal, perts[variant]), sensors, faults,
                                   cache, scheduler=None, workers=workers)
            parts.append((group, ds))
        ds = _concat(parts)
        ds.runs["variant"] = [r.variant for g, _ in parts for r in g]
        ds.attrs.update(data_campaign=campaign.name, data_campaign_seed=spec.seed,
                        data_campaign_spec=_jsonable(to_mapping(spec)), vehicle=vehicle)
        written[vehicle] = save_dataset(ds, out / vehicle)
        if log is not None:
            log(f"{vehicle}: {len(ds.runs)} runs, {len(ds.samples)} samples in "
                f"{time.perf_counter() - t0:.0f} s -> {written[vehicle]}")
    return written


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


@guarded_main
def main(argv: list[str] | None = None) -> int:
    """``python -m study.training_data CAMPAIGN --out DIR``."""
    p = ArgumentParser(prog="python -m study.training_data",
                                description="Simulate a data campaign: one dataset per vehicle.")
    p.add_argument("campaign", help="shipped name (study/datasets/NAME.toml) or campaign file")
    p.add_argument("--out", required=True, help="parent folder of the per-vehicle datasets")
    p.add_argument("--workers", type=int, default=1, help="simulation processes")
    args = p.parse_args(argv)
    simulate_data_campaign(args.campaign, args.out, workers=args.workers, log=print)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
