"""The estimators' own vehicle parameters: what a single-track model needs, nothing more.

A model-based estimator never reads the truth plant's parameter file (about 150 lines of
Magic Formula coefficients, one tyre on four wheels). It reads a :class:`SingleTrackParams`:
mass, yaw inertia, CoG position, steering ratio, the two *axle* cornering stiffnesses, the
tyre's peak friction and shape on the nominal road, and a few limits used to reject
implausible samples. Three ways to get one:

* a short TOML a user writes (see ``estimators/data/vehicles/*.toml``)::

      mass_kg = 1530.0
      yaw_inertia_kgm2 = 2300.0
      cog_to_front_axle_m = 1.11
      cog_to_rear_axle_m = 1.67
      steering_ratio = 16.0
      cornering_stiffness_front_n_rad = 1.0e5   # both front tyres together
      cornering_stiffness_rear_n_rad = 1.6e5

* identified from data (:mod:`estimators.identify`, ``python -m study.identify``);
* derived from a truth-plant preset (``study.oracle``): the "oracle" set, an upper bound that
  no real engineer has, labelled as such wherever it is used.

Names resolve to the files shipped in ``estimators/data/vehicles/``: ``sedan_d`` is the
D-class sedan identified from the J-turn training grid, ``sedan_d_oracle`` the plant-derived
set. Every file records where its numbers come from in ``source``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from estimators.validation import FileParameter
from vehicle.config import ConfigError, from_mapping, load_toml, param, to_mapping

#: Standard gravity [m/s^2].
G_M_S2 = 9.80665
_DATA_PACKAGE = "estimators.data.vehicles"


@dataclass(frozen=True)
class SingleTrackParams:
    """Numbers of the estimators' single-track model (SI units; axle values for both tyres)."""

    # Plausible ranges for a road vehicle, from a city car to a laden truck; a value outside
    # is refused, with the likely unit slip named (vehicle.config.UNIT_SLIPS).
    mass_kg: float = param("kg", ge=300.0, le=60000.0, doc="total vehicle mass")
    yaw_inertia_kgm2: float = param("kg m^2", ge=50.0, le=1.0e6,
                                    doc="yaw moment of inertia about the CoG")
    cog_to_front_axle_m: float = param("m", ge=0.2, le=8.0, doc="CoG to front axle distance (a)")
    cog_to_rear_axle_m: float = param("m", ge=0.2, le=8.0, doc="CoG to rear axle distance (b)")
    steering_ratio: float = param("1", ge=3.0, le=40.0,
                                  doc="steering-wheel angle / road-wheel angle")
    cornering_stiffness_front_n_rad: float = param(
        "N/rad", ge=5.0e3, le=3.0e6, doc="front axle cornering stiffness (both tyres)")
    cornering_stiffness_rear_n_rad: float = param(
        "N/rad", ge=5.0e3, le=3.0e6, doc="rear axle cornering stiffness (both tyres)")
    peak_friction: float = param(
        "1", gt=0.0, le=2.0, default=1.0,
        doc="tyre peak lateral friction coefficient on the nominal road")
    tyre_shape: float = param("1", gt=1.0, lt=2.0, default=1.3,
                              doc="Magic Formula shape factor C of the axle force law")
    track_m: float | None = param("m", ge=0.5, le=4.0, default=None,
                                  doc="track width (optional)")
    cog_height_m: float | None = param("m", ge=0.1, le=4.0, default=None,
                                       doc="CoG height (optional)")
    max_steering_wheel_angle_rad: float = param(
        # Up to three turns each way (1080 deg); 515 would be degrees.
        "rad", gt=0.0, le=6.0 * math.pi, default=math.radians(720.0),
        doc="largest plausible |steering-wheel angle|; beyond it a sample is a fault")
    max_steering_rate_rad_s: float = param(
        "rad/s", gt=0.0, le=100.0, default=math.radians(2000.0),
        doc="largest plausible |steering-wheel rate|; beyond it a sample is a fault")
    source: str = param("", default="", doc="where the numbers come from (provenance)")

    def validate(self, prefix: str = "") -> None:
        """Cross-field checks (called by :func:`vehicle.config.from_mapping`)."""
        ratio = self.cornering_stiffness_rear_n_rad / self.cornering_stiffness_front_n_rad
        if not 0.1 <= ratio <= 10.0:
            raise ConfigError(
                f"{prefix}cornering_stiffness_rear_n_rad: expected within 0.1..10 x the front "
                f"axle's [N/rad], got rear/front = {ratio:.3g}")

    # --- derived quantities ---------------------------------------------------------------
    @property
    def wheelbase_m(self) -> float:
        """Wheelbase a + b [m]."""
        return self.cog_to_front_axle_m + self.cog_to_rear_axle_m

    @property
    def static_axle_load_n(self) -> tuple[float, float]:
        """Static (front, rear) axle loads [N] from the CoG position."""
        w = self.mass_kg * G_M_S2
        return (w * self.cog_to_rear_axle_m / self.wheelbase_m,
                w * self.cog_to_front_axle_m / self.wheelbase_m)

    @property
    def understeer_gradient_rad_s2_m(self) -> float:
        """Linear understeer gradient K [rad/(m/s^2)] of the road-wheel angle.

        ``delta = L / R + K ay``; ``K = m (b Cr - a Cf) / (L Cf Cr)`` > 0 understeer.
        """
        a, b, L = self.cog_to_front_axle_m, self.cog_to_rear_axle_m, self.wheelbase_m
        cf, cr = self.cornering_stiffness_front_n_rad, self.cornering_stiffness_rear_n_rad
        return self.mass_kg * (b * cr - a * cf) / (L * cf * cr)

    def with_(self, **changes: Any) -> SingleTrackParams:
        """A copy with some fields changed (validated like a file)."""
        return from_mapping(SingleTrackParams, {**to_mapping(self), **changes})


def available_single_track() -> list[str]:
    """Names of the shipped estimator vehicle files."""
    root = resources.files(_DATA_PACKAGE)
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def single_track_from_mapping(data: dict[str, Any], *, origin: str = "") -> SingleTrackParams:
    """Validate a parsed mapping into :class:`SingleTrackParams` (errors name the field)."""
    try:
        return from_mapping(SingleTrackParams, data)
    except ConfigError as exc:
        raise ConfigError(f"{origin}: {exc}" if origin else str(exc)) from None


def load_single_track(vehicle: str | Path | SingleTrackParams) -> SingleTrackParams:
    """The estimators' vehicle parameters from a shipped name, a TOML path or the params.

    Parameters
    ----------
    vehicle : str, Path or SingleTrackParams
        A name from :func:`available_single_track` (e.g. ``"sedan_d"``), the path of a TOML
        file in the :class:`SingleTrackParams` layout, or the parameters themselves.

    Raises
    ------
    ConfigError
        Unknown name, unreadable file, or a field missing, unknown or out of range (the
        message names the file and the field). A truth-plant vehicle file (with a ``[tyre]``
        table) is refused with a hint: the estimators do not read the plant's tyre.
    """
    if isinstance(vehicle, SingleTrackParams):
        return vehicle
    text = str(vehicle)
    path = Path(text)
    if not (text.endswith(".toml") or path.is_file()):
        names = available_single_track()
        if text not in names:
            raise ConfigError(
                f"vehicle: unknown estimator vehicle {text!r}; shipped: {', '.join(names)} "
                "(or give the path of a TOML file)")
        path = Path(str(resources.files(_DATA_PACKAGE) / f"{text}.toml"))
    data = load_toml(path)
    if "tyre" in data or "powertrain" in data:
        raise ConfigError(
            f"{path}: this is a truth-plant vehicle file; the estimators read a single-track "
            "file (mass_kg, yaw_inertia_kgm2, cog_to_front_axle_m, cog_to_rear_axle_m, "
            "steering_ratio, cornering_stiffness_front_n_rad, cornering_stiffness_rear_n_rad)")
    return single_track_from_mapping(data, origin=str(path))


def vehicle_file() -> FileParameter:
    """The declaration of an estimator parameter that names its single-track vehicle file.

    Accepts a shipped name, a TOML path or a :class:`SingleTrackParams`; the study fills its
    ``estimator_vehicle`` into every parameter so declared, and the cache identity is the
    loaded set (:func:`load_single_track`).
    """
    return FileParameter("vehicle", load=load_single_track, loaded=SingleTrackParams)


def single_track_to_toml(params: SingleTrackParams, header: str = "") -> str:
    """TOML text of ``params`` (round-trips through :func:`load_single_track`)."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    for key, value in to_mapping(params).items():
        if value is None:
            continue
        if isinstance(value, str):
            lines.append(f"{key} = {json.dumps(value)}")
        else:
            lines.append(f"{key} = {float(value)!r}")
    return "\n".join(lines) + "\n"


__all__ = [
    "G_M_S2",
    "SingleTrackParams",
    "available_single_track",
    "load_single_track",
    "single_track_from_mapping",
    "single_track_to_toml",
    "vehicle_file",
]
