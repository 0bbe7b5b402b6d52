"""What a Monte Carlo campaign draws from, and the drawing (:mod:`study.campaign` runs it).

A campaign file (``study/studies/montecarlo.toml``, or a user's TOML with a ``[campaign]``
table) says how many records to draw and from what: vehicles of the fleet, manoeuvres, speed,
friction, roads (bank, grade, split friction, a friction step), per-run perturbations of the
truth vehicle (payload, tyre stiffness, wear) and sensor-fault classes. Every draw comes from
``numpy.random.default_rng([seed, record])``: record ``i`` is the same whatever ``n_records``,
and :func:`draw_records` with the same file gives the same records on any machine.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from study.atomic import file_sha256
from vehicle.config import ConfigError, from_mapping, load_toml, param
from vehicle.faults import fault_kind
from vehicle.manoeuvres import Scenario
from vehicle.perturb import Perturbation, PerturbationSpec, sample_perturbations
from vehicle.road import Road
from vehicle.sensors import load_sensor_spec

#: Manoeuvres a campaign can draw (``vehicle.manoeuvres.KINDS``); the default draws the first
#: nine. On request only: ``everyday`` (3 min), the ISO 4138 ``circle`` (a slow speed ramp) and
#: ``reverse``, whose speed is not from the campaign's speed range (see below); the shipped
#: ``montecarlo`` and ``robustness`` campaigns ask for it.
MANOEUVRES = ("dlc", "jturn", "sine", "launch", "sine_dwell", "slalom", "random_steer",
              "stop_and_go", "brake_in_turn", "everyday", "circle", "reverse")
DEFAULT_MANOEUVRES = MANOEUVRES[:9]
#: ``reverse`` is driven at parking speed: its speed is the drawn speed's position in
#: [speed_kmh_min, speed_kmh_max] mapped onto this range (km/h; 1 to 2 m/s), and its steering
#: angle the drawn angle times REVERSE_STEER_SCALE (60 to 360 deg: parking turns the wheel far).
REVERSE_SPEED_KMH = (3.6, 7.2)
REVERSE_STEER_SCALE = 3.0
#: Road features of the ``cover`` design, one record each at least.
ROAD_FEATURES = ("flat", "bank", "grade", "split_mu", "mu_step")

@dataclass(frozen=True, kw_only=True)
class CampaignSpec:
    """What a campaign draws from (a ``[campaign]`` table; every field has a default)."""

    n_records: int = param("1", gt=0, le=1_000_000, default=100)
    seed: int = param("1", ge=0, le=2**32 - 1, default=0,
                      doc="campaign seed; record i draws from [seed, i]")
    vehicles: tuple[str, ...] = param("", default=("sedan_d",),
                                      doc="plant presets, drawn uniformly")
    manoeuvres: tuple[str, ...] = param("", default=DEFAULT_MANOEUVRES, doc="drawn uniformly")
    design: str = param("", default="random",
                        doc="random: independent draws; cover: every manoeuvre, vehicle, "
                            "road feature and fault class at least once, the rest drawn")
    speed_kmh_min: float = param("km/h", gt=0, le=200, default=30.0)
    speed_kmh_max: float = param("km/h", gt=0, le=200, default=100.0)
    mu_min: float = param("1", gt=0, le=1.5, default=0.3)
    mu_max: float = param("1", gt=0, le=1.5, default=1.0)
    bank_deg_max: float = param("deg", ge=0, le=15, default=3.0, doc="|bank| drawn uniformly")
    grade_deg_max: float = param("deg", ge=0, le=15, default=4.0)
    p_split_mu: float = param("1", ge=0, le=1, default=0.1, doc="probability of split friction")
    p_mu_step: float = param("1", ge=0, le=1, default=0.1,
                             doc="probability of a friction step within the record")
    p_fault: float = param("1", ge=0, le=1, default=0.5,
                           doc="probability that a record carries one sensor-fault class")
    faults_from: str = param("", default="faulty",
                             doc="sensor spec whose [[faults]] are the fault classes")
    sensors: str = param("", default="default", doc="sensor spec of every record")
    variants_per_vehicle: int = param("1", gt=0, le=64, default=4)
    perturbation: PerturbationSpec = field(default_factory=PerturbationSpec)

    def validate(self, prefix: str = "") -> None:
        if self.speed_kmh_min > self.speed_kmh_max:
            raise ConfigError(f"{prefix}speed_kmh_min: expected <= speed_kmh_max "
                              f"({self.speed_kmh_max} km/h), got {self.speed_kmh_min}")
        if self.mu_min > self.mu_max:
            raise ConfigError(f"{prefix}mu_min: expected <= mu_max ({self.mu_max}), got "
                              f"{self.mu_min}")
        bad = [m for m in self.manoeuvres if m not in MANOEUVRES]
        if bad or not self.manoeuvres:
            raise ConfigError(f"{prefix}manoeuvres: expected a non-empty list of "
                              f"{list(MANOEUVRES)}, got {list(self.manoeuvres)}")
        if not self.vehicles:
            raise ConfigError(f"{prefix}vehicles: expected at least one preset")
        if self.design not in ("random", "cover"):
            raise ConfigError(f"{prefix}design: expected 'random' or 'cover', got "
                              f"{self.design!r}")


@dataclass(frozen=True, kw_only=True)
class Campaign:
    """A campaign file: a name, a description, the spec, the estimators, where it came from."""

    name: str
    description: str
    spec: CampaignSpec
    estimators: tuple[str, ...] | None
    source: str = ""


@dataclass(frozen=True)
class Record:
    """One drawn record: its scenario, the truth vehicle variant and its fault class."""

    index: int
    vehicle: str
    variant: int
    scenario: Any  # vehicle.manoeuvres.Scenario
    fault: str  # "" for none, else a class name from fault_classes()

    def as_row(self) -> dict[str, Any]:
        row = {"record": self.index, "vehicle": self.vehicle, "variant": self.variant,
               "fault": self.fault or "none"}
        row.update(self.scenario.as_row())
        row.update({f"road_{k}": v for k, v in _road_row(self.scenario.road).items()})
        return row


def _road_row(road) -> dict[str, Any]:
    return {"bank_deg": road.bank_deg, "grade_deg": road.grade_deg,
            "mu_right": road.mu_right if road.mu_right is not None else math.nan,
            "mu_step_to": road.mu_step_to if road.mu_step_to is not None else math.nan}


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file (errors name the key)."""
    path = Path(path)
    data = load_toml(path)
    unknown = sorted(set(data) - {"name", "description", "campaign", "estimators"})
    if unknown:
        raise ConfigError(f"{path}: {unknown[0]}: unknown key; known keys: campaign, "
                          "description, estimators, name")
    if "campaign" not in data:
        raise ConfigError(f"{path}: campaign: missing the [campaign] table")
    try:
        spec = from_mapping(CampaignSpec, data["campaign"], _path="campaign")
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    est = data.get("estimators")
    if est is not None and (not isinstance(est, list) or not all(isinstance(e, str)
                                                                 for e in est)):
        raise ConfigError(f"{path}: estimators: expected a list of names, got {est!r}")
    return Campaign(name=str(data.get("name", path.stem)),
                    description=str(data.get("description", "")), spec=spec,
                    estimators=tuple(est) if est is not None else None, source=str(path))


def campaign_label(source: str | Path) -> str:
    """How a report names a campaign file so that it holds on another machine: a shipped
    campaign as ``study/studies/<name>.toml``, any other file by the path it was given, each
    with the SHA-256 of its bytes (``""``: no file)."""
    from importlib import resources

    if not str(source):
        return ""
    path = Path(source)
    shipped = Path(str(resources.files("study.studies")))
    try:
        shown = f"study/studies/{path.resolve().relative_to(shipped.resolve())}"
    except ValueError:
        shown = str(source)
    digest = file_sha256(path) if path.is_file() else "n/a"
    return f"{shown} (sha256 {digest})"


def is_campaign_file(path: str | Path) -> bool:
    """Whether a TOML file is a campaign (has a ``[campaign]`` table)."""
    try:
        return "campaign" in load_toml(Path(path))
    except ConfigError:
        return False


# --- drawing ---------------------------------------------------------------------------------
def fault_classes(sensors: str = "faulty") -> dict[str, Any]:
    """Fault classes: ``kind:channel`` -> fault, from a sensor spec's ``[[faults]]``."""
    out: dict[str, Any] = {}
    for f in load_sensor_spec(sensors).faults:
        name = fault_kind(f)
        channel = getattr(f, "channel", "")
        key = f"{name}:{channel}" if channel else name
        k, i = key, 2
        while k in out:  # two faults of one kind on one channel: number them
            k, i = f"{key}#{i}", i + 1
        out[k] = f
    return out


def _road(rng: np.random.Generator, spec: CampaignSpec, feature: str | None) -> dict[str, Any]:
    """Bank, grade and friction changes; ``feature`` forces one (the ``cover`` design)."""
    # The same number of draws whatever the outcome, so later draws do not shift.
    bank, grade = rng.uniform(-1.0, 1.0, size=2)
    split, step = rng.uniform(size=2) < (spec.p_split_mu, spec.p_mu_step)
    mu_other = float(rng.uniform(spec.mu_min, spec.mu_max))
    step_at_s = float(rng.uniform(4.0, 10.0))
    road: dict[str, Any] = {"bank_deg": float(bank * spec.bank_deg_max),
                            "grade_deg": float(grade * spec.grade_deg_max)}
    if feature is not None:
        road = {"bank_deg": float(np.sign(bank) or 1.0) * max(spec.bank_deg_max, 1.75)
                if feature == "bank" else 0.0,
                "grade_deg": float(np.sign(grade) or 1.0) * max(spec.grade_deg_max, 2.0)
                if feature == "grade" else 0.0}
        split, step = feature == "split_mu", feature == "mu_step"
    if split:
        road["mu_right"] = mu_other
    elif step:
        road.update(mu_step_to=mu_other, mu_step_at_s=step_at_s)
    return road


def _scenario(manoeuvre: str, rng: np.random.Generator, spec: CampaignSpec, seed: int,
              road_feature: str | None = None):
    speed = float(rng.uniform(spec.speed_kmh_min, spec.speed_kmh_max))
    mu = float(rng.uniform(spec.mu_min, spec.mu_max))
    direction = str(rng.choice(["left", "right"]))
    road = Road(**_road(rng, spec, road_feature))
    angle = float(rng.uniform(20.0, 120.0))
    rate = float(rng.uniform(200.0, 500.0))
    freq = float(rng.uniform(0.3, 1.0))
    decel = float(rng.uniform(2.0, 6.0))
    kw: dict[str, Any] = {"manoeuvre": manoeuvre, "speed_kmh": speed, "mu": mu, "seed": seed,
                          "road": road, "direction": direction}
    if manoeuvre in ("jturn", "brake_in_turn"):
        kw.update(steering_wheel_angle_deg=angle, steering_rate_deg_s=rate)
        if manoeuvre == "jturn":
            kw["duration_s"] = 12.0
        else:
            kw["deceleration_m_s2"] = decel
    elif manoeuvre in ("sine", "slalom"):
        kw.update(steering_wheel_angle_deg=angle, frequency_hz=freq)
    elif manoeuvre in ("sine_dwell", "random_steer"):
        kw["steering_wheel_angle_deg"] = angle
    elif manoeuvre == "circle":
        kw["radius_m"] = float(rng.uniform(30.0, 100.0))
    elif manoeuvre == "reverse":
        # No extra draws (the record's later draws stay where they were): the drawn speed and
        # angle are rescaled to parking values.
        span = spec.speed_kmh_max - spec.speed_kmh_min
        u = (speed - spec.speed_kmh_min) / span if span > 0 else 0.5
        lo, hi = REVERSE_SPEED_KMH
        kw.update(speed_kmh=lo + u * (hi - lo), steering_rate_deg_s=rate,
                  steering_wheel_angle_deg=REVERSE_STEER_SCALE * angle)
    return _step_within_record(Scenario(**kw), forced=road_feature == "mu_step")


#: Where a friction step that the cover design must show moves when drawn after the record's
#: end: this fraction of the record (after the manoeuvre's start in every family).
STEP_IN_RECORD_FRACTION = 0.6


def _step_within_record(sc: Scenario, *, forced: bool) -> Scenario:
    """A friction step drawn at or after the end of a shorter record never happens (a 6.9 s sine
    with dwell, a step at 9.7 s): the record says so (no step) rather than being labelled a
    friction-step record, or, when the cover design must show a step, the step moves into the
    record. The physics of every record whose step happens is unchanged."""
    at = sc.road.mu_step_at_s
    duration = sc.record_duration_s
    if at is None or at < duration:
        return sc
    if forced:
        road = replace(sc.road, mu_step_at_s=STEP_IN_RECORD_FRACTION * duration)
    else:
        road = replace(sc.road, mu_step_to=None, mu_step_at_s=None)
    return replace(sc, road=road)


def draw_records(spec: CampaignSpec) -> list[Record]:
    """The campaign's records, each from ``default_rng([spec.seed, i])``.

    Record ``i`` draws, in this order: vehicle, variant, manoeuvre, scenario (speed, friction,
    direction, road, manoeuvre parameters), whether it carries a fault and which class. With
    ``design = "cover"`` the vehicle, manoeuvre, road feature and fault class of record ``i``
    are the ``i``-th of each list, cycled (so ``n_records`` >= the longest list covers every
    one at least once; the fault list starts with "none"); the rest is drawn.
    """
    classes = sorted(fault_classes(spec.faults_from)) if spec.p_fault > 0 else []
    cover = spec.design == "cover"
    need = max(len(spec.vehicles), len(spec.manoeuvres), len(ROAD_FEATURES), len(classes) + 1)
    if cover and spec.n_records < need:
        raise ConfigError(f"campaign.n_records: the cover design needs >= {need} records to "
                          f"cover every vehicle, manoeuvre, road feature and fault class, got "
                          f"{spec.n_records}")
    out = []
    for i in range(spec.n_records):
        rng = np.random.default_rng([spec.seed, i])
        vehicle = str(spec.vehicles[int(rng.integers(len(spec.vehicles)))])
        variant = int(rng.integers(spec.variants_per_vehicle))
        manoeuvre = str(spec.manoeuvres[int(rng.integers(len(spec.manoeuvres)))])
        feature = None
        if cover:
            vehicle = spec.vehicles[i % len(spec.vehicles)]
            manoeuvre = spec.manoeuvres[i % len(spec.manoeuvres)]
            feature = ROAD_FEATURES[i % len(ROAD_FEATURES)]
        scenario = _scenario(manoeuvre, rng, spec, seed=int(spec.seed * 1_000_003 + i) % 2**31,
                             road_feature=feature)
        has_fault, pick = rng.uniform(), rng.uniform()
        fault = classes[int(pick * len(classes))] if classes and has_fault < spec.p_fault else ""
        if cover:
            fault = (["", *classes])[i % (len(classes) + 1)]
        out.append(Record(index=i, vehicle=vehicle, variant=variant, scenario=scenario,
                          fault=fault))
    return out


def variant_perturbations(spec: CampaignSpec, vehicle: str) -> list[Perturbation]:
    """The truth perturbations of one vehicle's variants; variant 0 is the nominal car."""
    # Seeded by the campaign seed and the vehicle's name, so adding a vehicle to the fleet
    # leaves the others' variants as they were.
    name_seed = int.from_bytes(vehicle.encode()[:8].ljust(8, b"\0"), "little") % 2**31
    draws = sample_perturbations(spec.variants_per_vehicle, seed=(spec.seed * 7919 + name_seed)
                                 % 2**31, spec=spec.perturbation)
    return [Perturbation(), *draws[1:]]


def cell_name(rec: Record) -> str:
    """A record's cell name in the metrics: ``r<index>``."""
    return f"r{rec.index:05d}"


def in_record_order(frame: pd.DataFrame, records: Sequence[Record]) -> pd.DataFrame:
    """Rows by vehicle (first drawn first), estimator (first seen first), then record index.

    Chunks finish in any order and hold records sorted by length; the tables do not show it.
    Rows of one (estimator, record) keep their order (the metric order of the tidy table).
    """
    if frame.empty:
        return frame.reset_index(drop=True)
    vehicle_rank = {v: i for i, v in enumerate(dict.fromkeys(r.vehicle for r in records))}
    of_cell = {cell_name(r): (vehicle_rank[r.vehicle], r.index) for r in records}
    est_rank = {e: i for i, e in enumerate(dict.fromkeys(frame["estimator"]))}
    keys = pd.DataFrame({"v": [of_cell[c][0] for c in frame["cell"]],
                         "e": frame["estimator"].map(est_rank).to_numpy(),
                         "r": [of_cell[c][1] for c in frame["cell"]]})
    order = keys.sort_values(["v", "e", "r"], kind="stable").index
    return frame.iloc[order].reset_index(drop=True)
