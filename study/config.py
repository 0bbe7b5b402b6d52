"""Study files: what to simulate, which estimators to run with which parameters, how to score.

A study is a TOML file (the reference study ships as ``study/studies/reference.toml``)::

    name = "reference"
    vehicle = "sedan_d"          # preset name or TOML path (relative to the study file)
    sensors = "default"          # sensor spec name or TOML path
    estimators = ["ekf", "ukf"]  # optional; default: every registered one that can run

    [grid]                       # every (mu, speed) pair is one cell
    manoeuvre = "dlc"
    direction = "left_right"
    speeds_kmh = [30, 50, 70]
    mu = [0.3, 0.5, 0.85, 1.0]
    base_seed = 2000             # cell i gets seed base_seed + i (mu-major order)

    [warmup]
    exclude_s = 2.0              # initial time left out of every metric, every estimator

    [estimator_params.ekf]       # keyword arguments of the estimator's constructor
    mu_nominal = 1.0

Instead of ``[grid]`` a study may list ``[[scenario]]`` tables (the fields of
:class:`vehicle.manoeuvres.Scenario` plus an optional ``name``). Unknown keys, an unknown
estimator or parameter, and out-of-range values raise :class:`vehicle.config.ConfigError` with
the dotted key in the message.

A cell's road (bank, grade, split friction, a friction step: :class:`vehicle.road.Road`, the
type the Monte Carlo campaign draws) is a ``road`` table of the ``[[scenario]]``, or of the
``[grid]`` for all its cells; it is part of each run's row, so of the dataset's cache key::

    [[scenario]]
    name = "bank3"
    manoeuvre = "jturn"
    speed_kmh = 60
    mu = 1.0
    steering_wheel_angle_deg = 40
    road = { bank_deg = 3.0, grade_deg = -2.0 }   # or a [scenario.road] table

A ``[[scenario]]`` may also name its own car (``vehicle``: the plant, and for the estimators
that car's identified single-track set) and add sensor fault layers to the study's sensor spec
(``faults``: :mod:`vehicle.faults` tables, as a sensor spec's ``[[faults]]``), e.g. the
``limit`` study's rear-driven car and its vibration record beside a clean twin::

    [[scenario]]
    name = "dlc70_mu0.5_vibration"
    manoeuvre = "dlc"
    speed_kmh = 70
    mu = 0.5
    seed = 3002                                   # the clean twin's seed: the same base noise
    faults = [{ kind = "driving_vibration" }]

An oracle variant may be given a truth quantity of each cell, e.g. the friction-adaptive
filter's bound, the EKF told each cell's true road friction (each cell then gets its own
entry with its own value; the report labels the variant an oracle, †)::

    [estimator_variants.ekf_true_mu]
    estimator = "ekf"
    oracle = true                                 # required: a cell value is the truth
    params = { mu_nominal = "cell.mu" }           # cell.mu: the cell's friction (Scenario.mu)

On a friction step the value is the friction before the step (on split friction the left
wheels'); the report says so for those cells.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from estimators.registry import UnknownEstimatorError, available, get_class
from study.tasks import CELL_PREFIX, CELL_QUANTITIES, EstimatorVariant, check_estimator_names
from vehicle.config import ConfigError, from_mapping, load_toml, param
from vehicle.faults import fault_from_mapping
from vehicle.manoeuvres import DIRECTIONS, KINDS, Scenario
from vehicle.road import FLAT_ROAD, Road

STUDIES_PACKAGE = "study.studies"
DEFAULT_STUDY = "reference"


@dataclass(frozen=True, kw_only=True)
class GridSpec:
    """A full-factorial grid of cells: every friction value x every speed.

    Cells are ordered mu-major (as :func:`vehicle.grids.dlc_grid`), cell ``i`` gets seed
    ``base_seed + i``; with the defaults the grid equals the reference test grid.
    """

    manoeuvre: str = field(default="dlc", metadata={"choices": KINDS, "unit": ""})
    direction: str = field(default="left_right", metadata={"choices": DIRECTIONS, "unit": ""})
    speeds_kmh: tuple[float, ...] = param("km/h", gt=0, le=200, doc="target speeds")
    mu: tuple[float, ...] = param("1", gt=0, le=1.5, doc="road friction values")
    steering_wheel_angle_deg: float = param("deg", ge=0, le=720, default=0.0)
    steering_rate_deg_s: float = param("deg/s", gt=0, le=3000, default=400.0)
    frequency_hz: float = param("Hz", gt=0, le=5, default=0.5)
    duration_s: float | None = param("s", gt=2.0, le=600, default=None)
    base_seed: int = param("1", ge=0, le=2**32 - 1, default=2000)
    road: Road = param("", default=FLAT_ROAD, doc="the road of every cell (vehicle.road.Road)")

    def validate(self, prefix: str = "") -> None:
        for name in ("speeds_kmh", "mu"):
            values = getattr(self, name)
            if not values:
                raise ConfigError(f"{prefix}{name}: expected at least one value")
            if len(set(values)) != len(values):
                raise ConfigError(f"{prefix}{name}: values must be distinct, got {list(values)}")


@dataclass(frozen=True, kw_only=True)
class ScenarioSpec:
    """One explicitly listed cell (a ``[[scenario]]`` table)."""

    name: str = param("", default="")
    manoeuvre: str = field(default="dlc", metadata={"choices": KINDS, "unit": ""})
    direction: str = field(default="left_right", metadata={"choices": DIRECTIONS, "unit": ""})
    speed_kmh: float = param("km/h", gt=0, le=200)
    mu: float = param("1", gt=0, le=1.5)
    steering_wheel_angle_deg: float = param("deg", ge=0, le=720, default=0.0)
    steering_rate_deg_s: float = param("deg/s", gt=0, le=3000, default=400.0)
    frequency_hz: float = param("Hz", gt=0, le=5, default=0.5)
    duration_s: float | None = param("s", gt=2.0, le=600, default=None)
    seed: int = param("1", ge=0, le=2**32 - 1, default=0)
    deceleration_m_s2: float = param("m/s^2", gt=0, le=10, default=3.0)
    radius_m: float = param("m", gt=5, le=1000, default=40.0)
    speed_ramp_m_s2: float = param("m/s^2", gt=0, le=2, default=0.2)
    road: Road = param("", default=FLAT_ROAD, doc="the cell's road (vehicle.road.Road)")
    vehicle: str = param("", default="",
                         doc="the cell's car (preset or TOML path), for the plant and the "
                             "estimators; empty: the study's")
    faults: tuple[Any, ...] = param("", default=(),
                                    doc="fault layers (vehicle.faults tables) on this cell's "
                                        "sensors, after the study's sensor spec's own")


@dataclass(frozen=True, kw_only=True)
class WarmupPolicy:
    """What initial part of every record the metrics leave out (the same for every estimator).

    Parameters
    ----------
    exclude_s : float
        Time from the start of each record excluded from every metric [s]. The simulator's
        records begin with a 2 s straight run-in (``vehicle.manoeuvres.RUN_IN_S``), where
        the estimators settle from their initial state.
    """

    exclude_s: float = param("s", ge=0, le=60, default=0.0)

    def describe(self) -> str:
        if self.exclude_s == 0:
            return "no warm-up exclusion: every sample of every record is scored"
        return (f"the first {self.exclude_s:g} s of every record are excluded from every metric, "
                "for every estimator alike (estimators still run from t = 0)")


@dataclass(frozen=True, kw_only=True)
class ScoringPolicy:
    """Which samples the accuracy metrics score (the same for every estimator).

    Parameters
    ----------
    min_speed_kmh : float
        Samples where the reference speed (``true_vx``, else the ESP's ``vx``) is below this
        are not scored [km/h]: there the sideslip angle is undefined and the car is at rest
        (the benchmarks of the field gate at 5 km/h). The largest |vy| an estimator gives on
        those samples is reported separately, so a drift at rest stays visible.
    """

    min_speed_kmh: float = param("km/h", ge=0, le=100, default=5.0)

    @property
    def min_speed_m_s(self) -> float:
        return self.min_speed_kmh / 3.6

    def describe(self) -> str:
        if self.min_speed_kmh == 0:
            return "every sample is scored whatever the speed"
        return (f"samples below {self.min_speed_kmh:g} km/h (true vx where the data has it, "
                "else the ESP's vx) are not scored (standstill and walking pace, where the "
                "sideslip angle is undefined); the largest |vy| estimated there is reported "
                "as its own metric")


@dataclass(frozen=True, kw_only=True)
class StudyFile:
    """The top-level keys of a study file, as parsed (see :class:`Study`)."""

    name: str = param("")
    description: str = param("", default="")
    vehicle: str = param("", default="sedan_d")
    sensors: str = param("", default="default")
    estimators: tuple[str, ...] | None = param("", default=None)
    grid: GridSpec | None = param("", default=None)
    scenario: tuple[ScenarioSpec, ...] = param("", default=())
    warmup: WarmupPolicy = param("", default=WarmupPolicy())
    scoring: ScoringPolicy = param("", default=ScoringPolicy())
    estimator_params: dict | None = param("", default=None)
    estimator_vehicle: str | None = param("", default=None)
    estimator_variants: dict | None = param("", default=None)


@dataclass(frozen=True, kw_only=True)
class VariantFile:
    """One ``[estimator_variants.LABEL]`` table, as parsed."""

    estimator: str = param("")
    oracle: bool = param("", default=False)
    params: dict | None = param("", default=None)


@dataclass(frozen=True, kw_only=True)
class Cell:
    """One cell of a study: a name and the scenario simulated for it."""

    name: str
    scenario: Scenario
    vehicle: str = ""  # empty: the study's
    faults: tuple[Any, ...] = ()  # vehicle.faults layers added to the study's sensor spec


@dataclass(frozen=True, kw_only=True)
class Study:
    """A validated study.

    Attributes
    ----------
    name : str
        Study name (the default output folder is ``out/<name>/``).
    description : str
        One line for the report.
    vehicle, sensors : str
        Vehicle preset / sensor spec name, or an absolute TOML path.
    estimators : tuple of str or None
        Estimators to run; None means every registered one that can run on the streams.
    cells : tuple of Cell
        The cells, in report order.
    warmup : WarmupPolicy
        Initial time excluded from the metrics.
    scoring : ScoringPolicy
        The speed gate of the metrics.
    estimator_params : dict
        Estimator name -> constructor keyword arguments (TOML lists become tuples).
    estimator_vehicle : str
        The vehicle (preset or TOML path) given to every estimator with a ``vehicle``
        parameter that its parameters leave out (default: ``vehicle``, the simulated car).
    estimator_variants : dict
        Label -> :class:`study.tasks.EstimatorVariant`: labelled configurations of a
        registered estimator, selectable by label (e.g. an oracle with the plant's own
        parameters beside the same estimator with identified ones).
    source : str
        Where the study came from (``study reference`` or a file path).
    source_sha256 : str
        SHA-256 of the study file's bytes.
    """

    name: str
    description: str
    vehicle: str
    sensors: str
    estimators: tuple[str, ...] | None
    cells: tuple[Cell, ...]
    warmup: WarmupPolicy
    estimator_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    source: str = ""
    source_sha256: str = ""
    estimator_vehicle: str = ""
    estimator_variants: dict[str, Any] = field(default_factory=dict)
    scoring: ScoringPolicy = ScoringPolicy()

    def __post_init__(self) -> None:
        if not self.estimator_vehicle:  # the estimators model the simulated car by default
            object.__setattr__(self, "estimator_vehicle", self.vehicle)

    @property
    def scenarios(self) -> list[Scenario]:
        return [c.scenario for c in self.cells]

    @property
    def seeds(self) -> list[int]:
        return [c.scenario.seed for c in self.cells]

    def cell_vehicle(self, cell: Cell) -> str:
        """The plant vehicle of a cell (its own, else the study's)."""
        return cell.vehicle or self.vehicle

    def cell_estimator_vehicle(self, cell: Cell) -> str:
        """The vehicle the estimators of a cell get: a cell's own car names both plant and
        estimator vehicle (a preset name gives the estimators that car's identified set)."""
        return cell.vehicle or self.estimator_vehicle

    @property
    def uniform(self) -> bool:
        """Whether every cell has the study's vehicle and no faults of its own."""
        return all(not c.vehicle and not c.faults for c in self.cells)


def cell_name(speed_kmh: float, mu: float) -> str:
    """Default cell name, e.g. ``v30_mu0.85``."""
    return f"v{speed_kmh:g}_mu{mu:g}"


def _check_step_in_record(sc: Scenario) -> None:
    """A friction step timed at or after the end of its record would never happen: refuse it."""
    at = sc.road.mu_step_at_s
    if at is not None and at >= sc.record_duration_s:
        raise ConfigError(f"road.mu_step_at_s: expected a time within the record, 0 <= t < "
                          f"{sc.record_duration_s:g} [s] (its duration), got {at:g}: the "
                          "friction step would never happen")


def _grid_cells(g: GridSpec) -> list[Cell]:
    cells = []
    for m in g.mu:
        for v in g.speeds_kmh:
            try:
                sc = Scenario(manoeuvre=g.manoeuvre, speed_kmh=v, mu=m, direction=g.direction,
                              steering_wheel_angle_deg=g.steering_wheel_angle_deg,
                              steering_rate_deg_s=g.steering_rate_deg_s,
                              frequency_hz=g.frequency_hz, duration_s=g.duration_s,
                              seed=g.base_seed + len(cells), road=g.road)
                _check_step_in_record(sc)
            except ConfigError as exc:
                raise ConfigError(f"grid.{exc}") from None
            cells.append(Cell(name=cell_name(v, m), scenario=sc))
    return cells


def _listed_cells(specs: tuple[ScenarioSpec, ...], base: Path | None = None) -> list[Cell]:
    cells = []
    for i, s in enumerate(specs):
        # Field by field, not asdict: the road stays the validated Road it was parsed into.
        kw = {f.name: getattr(s, f.name) for f in dataclasses.fields(s)}
        name = kw.pop("name") or cell_name(s.speed_kmh, s.mu)
        vehicle, fault_tables = kw.pop("vehicle"), kw.pop("faults")
        try:
            sc = Scenario(**kw)
            _check_step_in_record(sc)
        except ConfigError as exc:
            raise ConfigError(f"scenario[{i}].{exc}") from None
        faults = tuple(fault_from_mapping(f, path=f"scenario[{i}].faults[{k}]")
                       for k, f in enumerate(fault_tables))
        cells.append(Cell(name=name, scenario=sc, vehicle=_resolve_path(vehicle, base),
                          faults=faults))
    names = [c.name for c in cells]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"scenario: cell names must be unique; repeated: {', '.join(dup)} "
                          "(give each [[scenario]] a distinct name)")
    return cells


def _tuples(value: Any) -> Any:
    """TOML arrays as tuples: estimator parameters are tuples (immutable, hashable)."""
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    return value


def check_estimator_name(name: str, key: str) -> type:
    """The registered class for ``name``; :class:`ConfigError` naming ``key`` if unknown."""
    try:
        return get_class(name)
    except UnknownEstimatorError as exc:
        raise ConfigError(f"{key}: {exc}") from None


def _estimator_params(raw: dict | None) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name, params in (raw or {}).items():
        key = f"estimator_params.{name}"
        cls = check_estimator_name(name, key)
        if not isinstance(params, dict):
            raise ConfigError(f"{key}: expected a table of constructor arguments, got {params!r}")
        known = cls._param_names() if hasattr(cls, "_param_names") else []
        for p in params:
            if p not in known:
                raise ConfigError(f"{key}.{p}: unknown parameter of estimator {name!r}; known "
                                  f"parameters: {', '.join(known) or '(none)'}")
        out[name] = {p: _tuples(v) for p, v in params.items()}
    return out


def _estimator_variants(raw: dict | None, base: Path | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for label, table in (raw or {}).items():
        key = f"estimator_variants.{label}"
        if not isinstance(table, dict):
            raise ConfigError(f"{key}: expected a table with estimator, oracle, params; got "
                              f"{table!r}")
        try:
            v = from_mapping(VariantFile, table)
        except ConfigError as exc:
            raise ConfigError(f"{key}.{exc}") from None
        cls = check_estimator_name(v.estimator, f"{key}.estimator")
        if label in _registered():
            raise ConfigError(f"{key}: the label {label!r} is a registered estimator's name; "
                              "expected a label of its own (e.g. ekf_oracle)")
        known = cls._param_names() if hasattr(cls, "_param_names") else []
        params = dict(v.params or {})
        for p in params:
            if p not in known:
                raise ConfigError(f"{key}.params.{p}: unknown parameter of estimator "
                                  f"{v.estimator!r}; known parameters: "
                                  f"{', '.join(known) or '(none)'}")
        cell = _cell_params(params, key, v.oracle)
        params = {p: (_resolve_path(x, base) if isinstance(x, str) else _tuples(x))
                  for p, x in params.items() if p not in cell}
        out[label] = EstimatorVariant(estimator=v.estimator, params=params, oracle=v.oracle,
                                      cell_params=cell)
    return out


def _cell_params(params: dict[str, Any], key: str, oracle: bool) -> dict[str, str]:
    """Parameter -> cell quantity of each ``"cell.<quantity>"`` value of a variant's params.

    Raises
    ------
    ConfigError
        An unknown quantity, or a cell quantity in a variant that is not ``oracle = true``
        (an estimator is never handed the truth unless the report labels it an oracle).
    """
    out = {}
    for p, x in params.items():
        if not (isinstance(x, str) and x.startswith(CELL_PREFIX)):
            continue
        quantity = x[len(CELL_PREFIX):]
        where = f"{key}.params.{p}"
        if quantity not in CELL_QUANTITIES:
            known = ", ".join(CELL_PREFIX + q for q in CELL_QUANTITIES)
            raise ConfigError(f"{where}: unknown cell quantity {x!r}; known: {known}")
        if not oracle:
            raise ConfigError(f"{where}: {x!r} hands the estimator {CELL_QUANTITIES[quantity]}"
                              ", the truth: expected oracle = true in this variant (it is "
                              "then labelled an oracle in the report)")
        out[p] = quantity
    return out


def cell_truth(cell: Cell) -> dict[str, float]:
    """Each cell quantity (:data:`study.tasks.CELL_QUANTITIES`) of ``cell``, for the oracle
    variants given it.

    The friction is the scenario's ``mu``: on a friction step (``road.mu_step_to``) the
    friction before the step, on split friction (``road.mu_right``) the left wheels'; the
    report names those cells.
    """
    return {"mu": float(cell.scenario.mu)}


def _registered() -> set[str]:
    return set(available())


def _resolve_path(value: str, base: Path | None) -> str:
    """A ``.toml`` path relative to the study file becomes absolute; names stay names."""
    if base is not None and value.endswith(".toml") and not Path(value).is_absolute():
        return str((base / value).resolve())
    return value


def study_from_mapping(data: dict[str, Any], *, source: str = "", base_dir: Path | None = None,
                       sha256: str = "") -> Study:
    """Validate a parsed study file and build the :class:`Study`.

    Parameters
    ----------
    data : dict
        The parsed TOML.
    source : str
        Label for messages and provenance.
    base_dir : Path, optional
        Folder that relative ``.toml`` paths (vehicle, sensors) are relative to.

    Raises
    ------
    ConfigError
        On any invalid key or value; the message starts with the source and the dotted key.
    """
    prefix = f"{source}: " if source else ""
    try:
        raw = from_mapping(StudyFile, data)
        if raw.grid is not None and raw.scenario:
            raise ConfigError("grid: give either [grid] or [[scenario]] tables, not both")
        if raw.grid is None and not raw.scenario:
            raise ConfigError("grid: missing; give a [grid] table or [[scenario]] tables")
        cells = (_grid_cells(raw.grid) if raw.grid is not None
                 else _listed_cells(raw.scenario, base_dir))
        variants = _estimator_variants(raw.estimator_variants, base_dir)
        if raw.estimators is not None:
            check_estimator_names(raw.estimators, "estimators", extra=variants)
        params = _estimator_params(raw.estimator_params)
        vehicle = _resolve_path(raw.vehicle, base_dir)
        est_vehicle = (_resolve_path(raw.estimator_vehicle, base_dir)
                       if raw.estimator_vehicle is not None else vehicle)
        return Study(name=raw.name, description=raw.description, vehicle=vehicle,
                     sensors=_resolve_path(raw.sensors, base_dir),
                     estimators=raw.estimators, cells=tuple(cells), warmup=raw.warmup,
                     estimator_params=params, source=source, source_sha256=sha256,
                     estimator_vehicle=est_vehicle, estimator_variants=variants,
                     scoring=raw.scoring)
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc}") from None


def available_studies() -> list[str]:
    """Names of the studies shipped with the package."""
    root = resources.files(STUDIES_PACKAGE)
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def study_path(name: str) -> Path:
    """Path of a shipped study file; :class:`ConfigError` listing the known ones if unknown."""
    names = available_studies()
    if name not in names:
        raise ConfigError(f"study {name!r} unknown; known studies: {', '.join(names)} "
                          "(or give a file with --config)")
    return Path(str(resources.files(STUDIES_PACKAGE) / f"{name}.toml"))


def load_study(name_or_path: str | Path = DEFAULT_STUDY) -> Study:
    """Load a shipped study by name, or a study TOML file by path.

    Raises
    ------
    ConfigError
        Unknown study name, unreadable file, or an invalid key or value (named in the message).
    """
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        path, source = p, str(p)
    else:
        path = study_path(str(name_or_path))
        source = f"study {name_or_path}"
    data = load_toml(path)
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    return study_from_mapping(data, source=source, base_dir=path.parent.resolve(), sha256=sha)
