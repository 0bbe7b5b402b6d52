"""Per-run perturbations of the truth vehicle: payload, tyre stiffness, tyre wear.

A Monte Carlo campaign simulates each record with a slightly different car than the one the
estimators are given (they keep the nominal parameters): a payload somewhere along the car,
tyres whose cornering stiffness is off by up to +-20 %, worn tyres with less grip.
:func:`perturb` applies one :class:`Perturbation` to a :class:`VehicleParams`;
:func:`sample_perturbations` draws them from a seed and a :class:`PerturbationSpec`.

Payload model: a point mass on the body at the CoG height, ``payload_x_m`` ahead of the
nominal CoG (negative: behind it). It moves the CoG (``a``, ``b``), adds to the total and the
sprung mass and, by the parallel-axis theorem, to the yaw inertia about the new CoG and to the
roll inertia about the roll axis; everything else (heights, tracks, suspension) is kept.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from vehicle.config import ConfigError, check_range, from_mapping, param, to_mapping
from vehicle.params import TyreParams, VehicleParams

__all__ = ["Perturbation", "PerturbationSpec", "perturb", "sample_perturbations"]


@dataclass(frozen=True, kw_only=True)
class Perturbation:
    """How one run's truth vehicle differs from the nominal one (the default: not at all)."""

    payload_kg: float = param("kg", ge=0, le=2000, default=0.0, doc="added point mass")
    payload_x_m: float = param("m", ge=-10, le=10, default=0.0,
                               doc="payload position ahead of the nominal CoG")
    cornering_stiffness_scale: float = param(
        "1", ge=0.5, le=2.0, default=1.0, doc="factor on every tyre's cornering stiffness (PKY1)")
    friction_scale: float = param(
        "1", ge=0.3, le=1.5, default=1.0,
        doc="factor on every tyre's peak friction (PDX1, PDX2, PDY1, PDY2): wear")

    def __post_init__(self) -> None:
        # Validated on construction too (not only when loaded from a file): a sampler or a
        # user's script builds these directly.
        for f in dataclasses.fields(self):
            check_range(f.name, float(getattr(self, f.name)), f.metadata)

    @property
    def is_nominal(self) -> bool:
        return self == Perturbation()


@dataclass(frozen=True, kw_only=True)
class PerturbationSpec:
    """Ranges :func:`sample_perturbations` draws from (each uniformly, independently)."""

    payload_max_kg: float = param("kg", ge=0, le=2000, default=300.0)
    #: the payload's position is drawn in [-payload_x_range_m, +payload_x_range_m].
    payload_x_range_m: float = param("m", ge=0, le=5, default=1.0)
    cornering_stiffness_range: float = param(
        "1", ge=0, lt=0.5, default=0.2, doc="scale drawn in 1 -+ this")
    friction_scale_min: float = param(
        "1", ge=0.3, le=1.0, default=0.85, doc="wear: scale drawn in [this, 1]")


def _tyre(t: TyreParams, p: Perturbation) -> TyreParams:
    # Kya is proportional to PKY1 (vehicle.tyre: |PKY1| FNOMIN sin(2 atan(Fz / (PKY2 FNOMIN)))),
    # the peaks Dx, Dy to PDX1 + PDX2 dfz and PDY1 + PDY2 dfz: one factor scales each exactly.
    s, w = p.cornering_stiffness_scale, p.friction_scale
    return dataclasses.replace(t, pky1=t.pky1 * s, pdx1=t.pdx1 * w, pdx2=t.pdx2 * w,
                               pdy1=t.pdy1 * w, pdy2=t.pdy2 * w)


def perturb(vehicle: VehicleParams, perturbation: Perturbation) -> VehicleParams:
    """The truth vehicle of one run: ``vehicle`` with ``perturbation`` applied.

    Parameters
    ----------
    vehicle : VehicleParams
        Nominal vehicle (what the estimators are given).
    perturbation : Perturbation
        Payload (kg, and its position in m ahead of the nominal CoG), cornering-stiffness
        scale (1), peak-friction scale (1).

    Returns
    -------
    VehicleParams
        A new, validated parameter set; ``vehicle`` itself when the perturbation is nominal.

    Raises
    ------
    ConfigError
        If the payload would move the CoG outside the wheelbase (names ``payload_x_m``).
    """
    p = perturbation
    if p.is_nominal:
        return vehicle
    v = vehicle
    m0, mp = v.mass_kg, p.payload_kg
    m = m0 + mp
    shift = mp * p.payload_x_m / m  # new CoG ahead of the old one, m
    a, b = v.cog_to_front_axle_m - shift, v.cog_to_rear_axle_m + shift
    if not (a > 0 and b > 0):
        raise ConfigError(
            f"payload_x_m: expected a payload that keeps the CoG between the axles "
            f"(-{v.cog_to_rear_axle_m} .. {v.cog_to_front_axle_m} m for the CoG), got "
            f"{p.payload_x_m} m with {mp} kg")
    # Parallel-axis theorem about the new CoG: the nominal car's CoG is `shift` behind it,
    # the payload `payload_x_m - shift` ahead of it.
    yaw = v.yaw_inertia_kgm2 + m0 * shift**2 + mp * (p.payload_x_m - shift) ** 2
    roll_arm = v.cog_height_m - v.roll_axis_height_at_cog_m
    roll = v.roll_inertia_kgm2 + mp * roll_arm**2
    changed = dataclasses.replace(
        v, mass_kg=m, sprung_mass_kg=v.sprung_mass_kg + mp, yaw_inertia_kgm2=yaw,
        roll_inertia_kgm2=roll, cog_to_front_axle_m=a, cog_to_rear_axle_m=b,
        tyre_front=_tyre(v.tyre_front, p), tyre_rear=_tyre(v.tyre_rear, p))
    # Through the loader's validation (ranges, signs, roll-centre heights) once more.
    return from_mapping(VehicleParams, to_mapping(changed))


def sample_perturbations(n: int, seed: int, spec: PerturbationSpec | None = None
                         ) -> list[Perturbation]:
    """Draw ``n`` perturbations, each field uniformly and independently (see the spec).

    Parameters
    ----------
    n : int
        Number of draws, >= 0.
    seed : int
        Seed of the draws (``numpy.random.default_rng``); the same seed gives the same list.
    spec : PerturbationSpec, optional
        Ranges; default :class:`PerturbationSpec()` (0..300 kg within +-1 m, stiffness
        +-20 %, friction 0.85..1).
    """
    if not isinstance(n, int) or n < 0:
        raise ValueError(f"n: expected a non-negative integer, got {n!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    s = spec or PerturbationSpec()
    rng = np.random.default_rng(seed)
    payload = rng.uniform(0.0, s.payload_max_kg, n)
    x = rng.uniform(-s.payload_x_range_m, s.payload_x_range_m, n)
    stiff = rng.uniform(1.0 - s.cornering_stiffness_range, 1.0 + s.cornering_stiffness_range, n)
    wear = rng.uniform(s.friction_scale_min, 1.0, n)
    return [Perturbation(payload_kg=float(payload[i]), payload_x_m=float(x[i]),
                         cornering_stiffness_scale=float(stiff[i]), friction_scale=float(wear[i]))
            for i in range(n)]
