"""Vehicle parameter types: frozen dataclasses loaded from TOML presets and validated on load.

Units are in the field names (``_m``, ``_kg``, ``_nm`` ...) and in each field's metadata
(:func:`vehicle.config.param`). Presets ship as package data under ``vehicle/data/presets``;
:func:`load_vehicle` takes a preset name or the path of a user's own file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from vehicle.config import ConfigError, check_range, from_mapping, load_toml, param

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True, kw_only=True)
class TyreParams:
    """Magic Formula (Pacejka 2002 / MF 5.2 style) coefficients at zero camber, plus relaxation.

    Coefficient names follow Pacejka, *Tire and Vehicle Dynamics*, 2nd ed.; all are
    dimensionless. Sign convention: slip angle ``alpha = atan(v_y,wheel / |v_x,wheel|)``
    (positive when the contact patch slides to the left) and the book's coefficients then give
    a lateral force opposing it (``Fy < 0`` for ``alpha > 0``). Longitudinal slip ``kappa =
    (omega R - v_x) / |v_x|`` gives ``Fx > 0`` for ``kappa > 0`` (driving).

    Ranges are wide around published passenger-car and light-truck sets (shape factors C of
    1-2, peak factors D of 1-1.5, stiffness factors of 15-45, curvature E <= 1 as the formula
    needs): they refuse a slip of digits or of a unit, not an unusual tyre.
    """

    fnomin_n: float = param("N", gt=0, le=30000, doc="nominal wheel load FNOMIN")
    unloaded_radius_m: float = param("m", gt=0, le=1.0, doc="unloaded radius R0")
    relaxation_length_lateral_m: float = param("m", gt=0, le=3.0, doc="lateral relaxation length")
    relaxation_length_longitudinal_m: float = param("m", gt=0, le=3.0,
                                                    doc="long. relaxation length")
    # Longitudinal, pure slip.
    pcx1: float = param("1", gt=0, le=5)
    pdx1: float = param("1", gt=0, le=5)
    pdx2: float = param("1", ge=-100, le=100, default=0.0)
    pex1: float = param("1", ge=-20, le=1)
    pex2: float = param("1", ge=-100, le=100, default=0.0)
    pex3: float = param("1", ge=-100, le=100, default=0.0)
    pex4: float = param("1", ge=-100, le=100, default=0.0)
    pkx1: float = param("1", gt=0, le=200)
    pkx2: float = param("1", ge=-100, le=100, default=0.0)
    pkx3: float = param("1", ge=-100, le=100, default=0.0)
    phx1: float = param("1", ge=-100, le=100, default=0.0)
    phx2: float = param("1", ge=-100, le=100, default=0.0)
    pvx1: float = param("1", ge=-100, le=100, default=0.0)
    pvx2: float = param("1", ge=-100, le=100, default=0.0)
    # Lateral, pure slip.
    pcy1: float = param("1", gt=0, le=5)
    pdy1: float = param("1", ge=-5, le=5)
    pdy2: float = param("1", ge=-100, le=100, default=0.0)
    pey1: float = param("1", ge=-20, le=1)
    pey2: float = param("1", ge=-100, le=100, default=0.0)
    pey3: float = param("1", ge=-100, le=100, default=0.0)
    pky1: float = param("1", ge=-200, le=200)
    pky2: float = param("1", gt=0, le=20)
    phy1: float = param("1", ge=-100, le=100, default=0.0)
    phy2: float = param("1", ge=-100, le=100, default=0.0)
    pvy1: float = param("1", ge=-100, le=100, default=0.0)
    pvy2: float = param("1", ge=-100, le=100, default=0.0)
    # Combined slip.
    rbx1: float = param("1", ge=-100, le=100)
    rbx2: float = param("1", ge=-100, le=100)
    rcx1: float = param("1", gt=0, le=5)
    rex1: float = param("1", ge=-100, le=100, default=0.0)
    rhx1: float = param("1", ge=-100, le=100, default=0.0)
    rby1: float = param("1", ge=-100, le=100)
    rby2: float = param("1", ge=-100, le=100)
    rby3: float = param("1", ge=-100, le=100, default=0.0)
    rcy1: float = param("1", gt=0, le=5)
    rey1: float = param("1", ge=-100, le=100, default=0.0)
    rhy1: float = param("1", ge=-100, le=100, default=0.0)
    rvy1: float = param("1", ge=-100, le=100, default=0.0)
    rvy2: float = param("1", ge=-100, le=100, default=0.0)
    rvy3: float = param("1", ge=-100, le=100, default=0.0)
    rvy4: float = param("1", ge=-100, le=100, default=0.0)
    rvy5: float = param("1", ge=-100, le=100, default=0.0)
    rvy6: float = param("1", ge=-100, le=100, default=0.0)

    def validate(self, prefix: str = "") -> None:
        # Peak factor and cornering stiffness must have the signs the force convention needs.
        if self.pdy1 * self.pky1 <= 0:
            raise ConfigError(
                f"{prefix}pky1: must have the sign of pdy1 (got pdy1={self.pdy1}, "
                f"pky1={self.pky1})"
            )


@dataclass(frozen=True, kw_only=True)
class PowertrainParams:
    """Engine map, torque converter, automatic gearbox with shift schedule, final drive."""

    engine_speed_breakpoints_rad_s: tuple[float, ...] = param("rad/s", gt=0, le=2000)
    throttle_breakpoints: tuple[float, ...] = param("1", ge=0, le=1)
    #: rows: throttle breakpoints, columns: engine speed breakpoints.
    engine_torque_map_nm: tuple[tuple[float, ...], ...] = param("N m", ge=-2000, le=5000)
    engine_inertia_kgm2: float = param("kg m^2", gt=0, le=5)
    idle_speed_rad_s: float = param("rad/s", gt=0, le=300)
    idle_controller_gain_s_rad: float = param("s/rad", ge=0, le=1,
                                              doc="idle governor throttle/(rad/s)")
    max_engine_speed_rad_s: float = param("rad/s", gt=0, le=2000, doc="fuel cut-off speed")
    converter_speed_ratio_breakpoints: tuple[float, ...] = param("1", ge=0, le=1)
    converter_capacity_nm_s2_rad2: tuple[float, ...] = param(
        "N m s^2/rad^2", ge=0, le=0.1, doc="pump torque / pump speed^2 (= 1/K^2), 0 at coupling"
    )
    converter_torque_ratio: tuple[float, ...] = param("1", ge=1, le=5)
    gear_ratios: tuple[float, ...] = param("1", gt=0, le=20)
    final_drive_ratio: float = param("1", gt=0, le=20)
    #: the default (files that leave it out) is about a five-speed automatic's first gear.
    reverse_gear_ratio: float = param("1", lt=0, default=-3.2,
                                      doc="gearbox ratio in reverse (negative: the output "
                                          "turns backwards); the final drive multiplies it")
    driveline_efficiency: float = param("1", gt=0, le=1)
    driveline_inertia_kgm2: float = param("kg m^2", ge=0, le=10,
                                          doc="turbine+gearbox at the wheels")
    driven_axle: str = param("", doc="'front' or 'rear'")
    #: vehicle speed at which gear i upshifts to i+1, at zero and at full throttle.
    upshift_speed_zero_throttle_kmh: tuple[float, ...] = param("km/h", gt=0, le=400)
    upshift_speed_full_throttle_kmh: tuple[float, ...] = param("km/h", gt=0, le=400)
    downshift_hysteresis_kmh: float = param("km/h", gt=0, le=100)
    min_shift_interval_s: float = param("s", ge=0, le=10)

    def validate(self, prefix: str = "") -> None:
        n_thr, n_spd = len(self.throttle_breakpoints), len(self.engine_speed_breakpoints_rad_s)
        if len(self.engine_torque_map_nm) != n_thr or any(
            len(row) != n_spd for row in self.engine_torque_map_nm
        ):
            raise ConfigError(
                f"{prefix}engine_torque_map_nm: expected {n_thr} rows of {n_spd} values "
                "(throttle x engine speed)"
            )
        for name in ("engine_speed_breakpoints_rad_s", "throttle_breakpoints",
                     "converter_speed_ratio_breakpoints"):
            bp = getattr(self, name)
            if len(bp) < 2 or any(b <= a for a, b in zip(bp, bp[1:], strict=False)):
                raise ConfigError(f"{prefix}{name}: expected >= 2 strictly increasing values")
        n_sr = len(self.converter_speed_ratio_breakpoints)
        if self.converter_capacity_nm_s2_rad2[-1] != 0.0 or self.converter_speed_ratio_breakpoints[
                -1] != 1.0:
            raise ConfigError(
                f"{prefix}converter_capacity_nm_s2_rad2: the last speed ratio must be 1.0 with "
                "capacity 0 (a fluid coupling transmits no torque at equal speeds)"
            )
        for name in ("converter_capacity_nm_s2_rad2", "converter_torque_ratio"):
            if len(getattr(self, name)) != n_sr:
                raise ConfigError(f"{prefix}{name}: expected {n_sr} values (one per speed ratio)")
        n_up = len(self.gear_ratios) - 1
        for name in ("upshift_speed_zero_throttle_kmh", "upshift_speed_full_throttle_kmh"):
            if len(getattr(self, name)) != n_up:
                raise ConfigError(f"{prefix}{name}: expected {n_up} values (one per upshift)")
        if self.driven_axle not in ("front", "rear"):
            raise ConfigError(
                f"{prefix}driven_axle: expected 'front' or 'rear', got {self.driven_axle!r}"
            )
        for row_i, row in enumerate(self.engine_torque_map_nm):
            for col_i, v in enumerate(row):
                check_range(f"{prefix}engine_torque_map_nm[{row_i}][{col_i}]", v, {"unit": "N m"})


@dataclass(frozen=True, kw_only=True)
class BrakeParams:
    """Hydraulic brakes: torque proportional to pedal, fixed front/rear split."""

    max_brake_torque_nm: float = param("N m", gt=0, le=100000,
                                       doc="sum over four wheels at full pedal")
    front_fraction: float = param("1", ge=0, le=1)


@dataclass(frozen=True, kw_only=True)
class VehicleParams:
    """A four-wheel vehicle: body, suspension (roll), wheels, steering, resistances, subsystems.

    Steering geometry: the road-wheel angle is ``steering_wheel_angle / steering_ratio`` at the
    axle centre; each front wheel's angle follows Ackermann geometry scaled by
    ``ackermann_fraction`` (0 = parallel steer, 1 = full Ackermann). The rear wheels do not
    steer. Camber is zero.
    """

    name: str = param("")
    # Plausible ranges for a road vehicle (a value outside is refused with the likely unit
    # slip, vehicle.config.UNIT_SLIPS).
    mass_kg: float = param("kg", ge=300.0, le=60000.0, doc="total mass")
    sprung_mass_kg: float = param("kg", gt=0, le=10000)
    yaw_inertia_kgm2: float = param("kg m^2", ge=50.0, le=1.0e6, doc="total, about the CoG")
    roll_inertia_kgm2: float = param("kg m^2", gt=0, le=10000,
                                     doc="sprung mass about its roll axis")
    cog_to_front_axle_m: float = param("m", ge=0.2, le=8.0)
    cog_to_rear_axle_m: float = param("m", ge=0.2, le=8.0)
    track_front_m: float = param("m", ge=0.5, le=4.0)
    track_rear_m: float = param("m", ge=0.5, le=4.0)
    cog_height_m: float = param("m", ge=0.1, le=4.0)
    roll_centre_height_front_m: float = param("m", ge=0, le=1.0)
    roll_centre_height_rear_m: float = param("m", ge=0, le=1.0)
    roll_stiffness_front_nm_rad: float = param("N m/rad", gt=0, le=1e6)
    roll_stiffness_rear_nm_rad: float = param("N m/rad", gt=0, le=1e6)
    roll_damping_front_nms_rad: float = param("N m s/rad", ge=0, le=1e5)
    roll_damping_rear_nms_rad: float = param("N m s/rad", ge=0, le=1e5)
    wheel_radius_m: float = param("m", ge=0.1, le=1.5, doc="effective rolling radius")
    wheel_inertia_kgm2: float = param("kg m^2", gt=0, le=20, doc="per wheel, spin axis")
    steering_ratio: float = param("1", ge=3.0, le=40.0)
    ackermann_fraction: float = param("1", ge=0, le=1)
    # Up to three turns each way (1080 deg): 515 would be degrees.
    max_steering_wheel_angle_rad: float = param("rad", gt=0, le=18.85)
    width_m: float = param("m", ge=0.5, le=4.0)
    length_m: float = param("m", ge=1.0, le=30.0)
    drag_coefficient: float = param("1", ge=0, le=2)
    frontal_area_m2: float = param("m^2", ge=0, le=10)
    air_density_kg_m3: float = param("kg/m^3", gt=0, le=2.0, default=1.2)
    rolling_resistance_coefficient: float = param("1", ge=0, le=0.1)
    #: Tyres of the front and of the rear axle (a file's ``[tyre]`` table gives both; see
    #: :func:`vehicle_from_mapping`).
    tyre_front: TyreParams = param("")
    tyre_rear: TyreParams = param("")
    powertrain: PowertrainParams = param("")
    brakes: BrakeParams = param("")

    def validate(self, prefix: str = "") -> None:
        if self.sprung_mass_kg >= self.mass_kg:
            raise ConfigError(
                f"{prefix}sprung_mass_kg: expected < mass_kg = {self.mass_kg} kg, got "
                f"{self.sprung_mass_kg}"
            )
        for axle in ("front", "rear"):
            h = getattr(self, f"roll_centre_height_{axle}_m")
            if h >= self.cog_height_m:
                raise ConfigError(
                    f"{prefix}roll_centre_height_{axle}_m: expected below cog_height_m = "
                    f"{self.cog_height_m} m, got {h}"
                )

    # Derived quantities: computed, never stored twice.
    @property
    def tyre(self) -> TyreParams:
        """The tyre of both axles; a :class:`ConfigError` if the axles have different tyres
        (use :attr:`tyre_front` / :attr:`tyre_rear`, or :meth:`axle_tyres`)."""
        if self.tyre_front != self.tyre_rear:
            raise ConfigError(
                f"{self.name}: tyre: the front and rear axles have different tyres; use "
                "tyre_front and tyre_rear")
        return self.tyre_front

    @property
    def axle_tyres(self) -> tuple[TyreParams, TyreParams]:
        """(front, rear) tyres."""
        return (self.tyre_front, self.tyre_rear)

    @property
    def same_tyre_on_both_axles(self) -> bool:
        return self.tyre_front == self.tyre_rear

    @property
    def wheelbase_m(self) -> float:
        return self.cog_to_front_axle_m + self.cog_to_rear_axle_m

    @property
    def unsprung_mass_per_wheel_kg(self) -> float:
        return (self.mass_kg - self.sprung_mass_kg) / 4.0

    @property
    def static_axle_load_n(self) -> tuple[float, float]:
        """Static (front, rear) axle loads in N."""
        w = self.mass_kg * GRAVITY_M_S2
        return (w * self.cog_to_rear_axle_m / self.wheelbase_m,
                w * self.cog_to_front_axle_m / self.wheelbase_m)

    @property
    def roll_axis_height_at_cog_m(self) -> float:
        f = self.cog_to_front_axle_m / self.wheelbase_m
        return self.roll_centre_height_front_m + f * (
            self.roll_centre_height_rear_m - self.roll_centre_height_front_m
        )


PRESETS_PACKAGE = "vehicle.data.presets"


def available_presets() -> list[str]:
    """Names of the vehicle presets shipped with the package."""
    root = resources.files(PRESETS_PACKAGE)
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


#: Key of a vehicle file naming the preset or file it inherits from.
BASE_KEY = "base"
_AXLE_TYRE_KEYS = ("tyre_front", "tyre_rear")


def merge_tables(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """``override`` laid over ``base``: nested tables merged key by key, anything else
    (numbers, strings, lists) replaced whole."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def _preset_path(name: str) -> Path:
    names = available_presets()
    if name not in names:
        raise ConfigError(
            f"vehicle preset {name!r} unknown; known presets: {', '.join(names)} (or give the "
            "path of a .toml file)"
        )
    return Path(str(resources.files(PRESETS_PACKAGE) / f"{name}.toml"))


def _is_path(ref: str | Path) -> bool:
    text = str(ref)
    return isinstance(ref, Path) or text.endswith(".toml") or "/" in text or "\\" in text


def resolved_vehicle_mapping(preset_or_path: str | Path = "sedan_d",
                             _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The vehicle file's table with its ``base`` chain resolved (nothing validated yet).

    ``base`` names a preset or a ``.toml`` path (relative to the file that names it); the
    file's own keys are laid over the base's (:func:`merge_tables`). A file with a base and no
    ``name`` is named after its file (stem).
    """
    if _is_path(preset_or_path) or Path(preset_or_path).exists():
        path = Path(preset_or_path)
    else:
        path = _preset_path(str(preset_or_path))
    key = path.resolve()
    if key in _seen:
        chain = " -> ".join(str(p) for p in (*_seen, key))
        raise ConfigError(f"{path}: base: files inherit from each other in a cycle ({chain})")
    data = load_toml(path)
    base = data.pop(BASE_KEY, None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{path}: base: expected a preset name or a .toml path, got {base!r}")
    ref: str | Path = path.parent / base if _is_path(base) else base
    try:
        parent = resolved_vehicle_mapping(ref, (*_seen, key))
    except ConfigError as exc:
        raise ConfigError(f"{path}: base = {base!r}: {exc}") from None
    merged = merge_tables(parent, data)
    if "name" not in data:
        merged["name"] = path.stem
    return merged


def load_vehicle(preset_or_path: str | Path = "sedan_d") -> VehicleParams:
    """Load vehicle parameters from a shipped preset name or a TOML file path.

    A file may start from another with ``base = "sedan_d"`` (any preset name, or a path
    relative to the file) and give only the fields it changes; nested tables are merged key by
    key. Tyres: ``[tyre]`` for both axles, ``[tyre_front]`` / ``[tyre_rear]`` for one axle
    (each laid over ``[tyre]``), see :func:`vehicle_from_mapping`.

    Parameters
    ----------
    preset_or_path : str or Path
        A preset name (see :func:`available_presets`) or the path of a TOML file with the same
        layout as the presets.

    Raises
    ------
    ConfigError
        Unknown preset (the message lists the known ones), unreadable file, a ``base`` cycle,
        or any invalid field (the message names its dotted path).
    """
    is_file = _is_path(preset_or_path) or Path(preset_or_path).exists()
    source = str(preset_or_path) if is_file else f"preset {preset_or_path}"
    data = resolved_vehicle_mapping(preset_or_path)
    try:
        return vehicle_from_mapping(data)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def vehicle_from_mapping(data: Mapping[str, Any]) -> VehicleParams:
    """Build and validate :class:`VehicleParams` from an already parsed mapping.

    ``tyre`` (a table) is the tyre of both axles; ``tyre_front`` and ``tyre_rear`` override
    its keys for one axle (or give the whole tyre). With only ``tyre`` an error names
    ``tyre.<field>``; otherwise it names the axle's table.
    """
    data = dict(data)
    if BASE_KEY in data:
        raise ConfigError(f"{BASE_KEY}: only a vehicle file can have a base (load it with "
                          "load_vehicle)")
    shared = data.pop("tyre", None)
    if shared is not None and not isinstance(shared, Mapping):
        raise ConfigError(f"tyre: expected a table, got {shared!r}")
    own = {k: k in data for k in _AXLE_TYRE_KEYS}
    if shared is not None:
        for key in _AXLE_TYRE_KEYS:
            axle = data.get(key, {})
            if not isinstance(axle, Mapping):
                raise ConfigError(f"{key}: expected a table, got {axle!r}")
            data[key] = merge_tables(shared, axle)
    try:
        return from_mapping(VehicleParams, data)
    except ConfigError as exc:
        msg = str(exc)
        # Both axles were built from [tyre] alone: name the table the user wrote.
        for key in _AXLE_TYRE_KEYS:
            if shared is not None and not own[key] and msg.startswith(f"{key}."):
                msg = "tyre." + msg[len(key) + 1:]
        raise ConfigError(msg) from None


def roll_gradient_rad_per_m_s2(p: VehicleParams) -> float:
    """Steady-state roll angle per unit lateral acceleration (rad per m/s^2), rigid-axle sum."""
    h_arm = p.cog_height_m - p.roll_axis_height_at_cog_m
    k = p.roll_stiffness_front_nm_rad + p.roll_stiffness_rear_nm_rad
    denom = k - p.sprung_mass_kg * GRAVITY_M_S2 * h_arm
    if denom <= 0:
        return math.inf
    return p.sprung_mass_kg * h_arm / denom
