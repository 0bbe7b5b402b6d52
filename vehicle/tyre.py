"""Steady-state tyre force law of the truth plant: Pacejka Magic Formula, zero camber.

Structure of MF 5.2 / "Pacejka 2002" (Pacejka, *Tire and Vehicle Dynamics*, 2nd ed., sec. 4.3.2)
with pure and combined slip, load sensitivity and road-friction scaling. All user scaling factors
lambda are 1 except lambda_mu. Relaxation (transient slip) is not here: the plant integrates the
slip states and calls :func:`tyre_forces` with them once per step.

Conventions
-----------
Vehicle frame x forward, y left, z up; forces are returned in the wheel frame (x along the wheel
heading, y to its left).

``alpha`` (rad)
    Slip angle, ``tan(alpha) = v_y,wheel / |v_x,wheel|``: positive when the contact patch slides
    to the left. The formulas use the book's ``alpha* = tan(alpha)``; ``alpha`` is clipped to
    [-pi/2, pi/2], the range its definition allows.
``kappa`` (1)
    Longitudinal slip ``(omega R - v_x) / |v_x|``; clipped to +-1e6 (the curves are flat there)
    so that no product overflows.
``fz`` (N)
    Wheel load. ``fz <= 0`` (wheel lifted) gives exactly zero force; loads above 1e12 N are
    clipped there (only so that no product overflows). Load sensitivity uses
    ``dfz = (fz - FNOMIN) / FNOMIN``; above ``4 FNOMIN`` the load-dependent coefficients are held at
    their ``4 FNOMIN`` values and the forces grow in proportion to the load (the book's linear
    law would make the lateral peak coefficient vanish near ``7.8 FNOMIN``).
``mu`` (1)
    Road friction, ``lambda_mu``: the book's tyre was measured on a road with ``mu = 1``. It scales
    the peak factors Dx, Dy and, as in MF 5.2 (not the 2nd edition's digressive ``lambda'_mu``),
    the vertical shifts SVx, SVy, SVyk. The slip stiffnesses are not scaled (B = K / (C D)
    absorbs it). Must be > 0 (accepted range [1e-6, 1e3], so that no product overflows;
    a ValueError names ``mu`` otherwise). Because K is kept, the pure-slip curves narrow as
    ``1/mu``; for the rest of the force field to narrow with them, the horizontal shifts SHx,
    SHy are scaled by ``mu`` too (``lambda_Hx = lambda_Hy = mu``) and the combined-slip functions
    take ``kappa / mu`` and ``alpha* / mu``. The result is an exact similarity law,
    ``F(kappa, alpha*; mu) = mu F(kappa / mu, alpha* / mu; 1)``: the slope at zero slip does not
    depend on ``mu`` and the combined-slip resultant keeps the same bound on every road. With the
    book's unscaled combined functions the resultant would reach 1.4 times the pure-slip peak at
    ``mu = 0.1`` (both forces peak at slips too small for the weights to act).
``side``
    +1 for a tyre on the right of the car, -1 for one on the left. The shifts (PHY1, PVY1,
    RHX1, RBY3, RVY*, and the PEY3 asymmetry) make one tyre handed, like ply-steer and conicity.
    The published set is taken as a right-side tyre; a left tyre is mounted mirrored, so it is
    evaluated at ``-alpha`` and its Fy negated. A symmetric car then has no net side force at
    zero slip, and ``Fy(side=-1, -alpha) == -Fy(side=+1, alpha)``, ``Fx`` equal.

Signs of the book's terms in this convention (Table A3.1 set, 205/60R15, checked numerically
at ``fz = FNOMIN``):

- Lateral: PDY1 < 0 and PKY1 < 0 (the published, ISO-signed set), so
  ``By = Kya / (Cy Dy) > 0`` and ``Fy`` has the sign of ``Dy * alpha``: ``Fy < 0`` for
  ``alpha > 0``, opposing the sliding. Kept as published; nothing is negated.
  ``|Kya| = 46.01 kN/rad`` and ``mu_y = |PDY1| = 0.99`` at 4 kN.
- Longitudinal: PDX1 > 0, PKX1 > 0, so ``Fx > 0`` for ``kappa > 0`` (traction).
  ``SHx = PHX1 + PHX2 dfz = -0.002`` gives ``Fx(kappa=0) = Kxk SHx`` (about -170 N at 4 kN): a
  free-rolling wheel settles at ``kappa = +0.002`` with ``Fx = 0``; this is no rolling resistance.
- Pure-slip shifts: ``SHy = +0.003``, ``SVy = +0.045 Fz`` at FNOMIN: at ``alpha = 0`` a right
  tyre pushes ``Kya SHy + SVy`` (about +42 N) to the left, a left tyre as much to the right. The
  pure-slip force peaks at ``Dy - SVy`` for ``alpha > 0`` and ``Dy + SVy`` for ``alpha < 0`` (4.5 %
  above Dy at FNOMIN); :func:`peak_friction` returns ``D / Fz``, the mean of the two.
- Combined slip (slips normalised by mu as above; figures for ``mu = 1``): RBX2 and RBY2 only
  enter squared. ``Gxa`` is even in ``alpha* + RHX1`` and ``Gyk`` in ``kappa + RHY1``; at
  ``alpha = 0`` (``kappa = 0``) the weight is exactly 1, and just beside it (at
  ``alpha* = -RHX1``) it is ``1 / Gxa0``, at most 0.45 % above 1.
  ``DVyk = mu_y Fz (RVY1 + RVY2 dfz) cos(atan(RVY4 alpha*))`` uses the signed ``mu_y < 0``; with
  RVY6 < 0 the kappa-induced side force ``SVyk`` of a right tyre points left under traction and
  right under braking, up to 210 N at 4 kN near ``|kappa| = 0.1``, fading with ``|alpha|``
  (RVY4 = 35); mirrored on the left, so straight braking of a symmetric car gives no net side
  force.
- Departure from the book: with RCX1 = 1.092 and RCY1 = 1.081 > 1 the book's weights
  ``cos(C atan(.))`` turn negative at large slip (``|alpha| > ~32 deg`` for Fx,
  ``|kappa| > ~1.3`` for Fy, at ``mu = 1``) and would reverse the force by up to 14 % and 13 %;
  a reduction factor cannot reverse a friction force, so both weights are clipped at 0.

Resultant bound: the published combined-slip weights let Fx stay at 96 % of its peak while Fy
reaches 42 % of its own (near ``kappa = 0.17 mu``, ``alpha = -0.053 mu``), so ``|F|`` exceeds
``max(mu_x, mu_y) fz`` by up to 1.2 % at FNOMIN, 0.5 % above 8 kN, and 3.09 % as ``fz -> 0``
(coefficients extrapolated to ``dfz = -1``); these are maxima found by optimisation, the same on
every road. :data:`RESULTANT_MARGIN` states the bound with headroom.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from vehicle.batch_params import PER_RUN_TYRE_FIELDS, per_run
from vehicle.params import TyreParams

__all__ = [
    "RESULTANT_MARGIN",
    "TyreBatch",
    "cornering_stiffness",
    "longitudinal_slip_stiffness",
    "peak_friction",
    "tyre_forces",
]

#: Stated bound: ``|(Fx, Fy)| <= (1 + RESULTANT_MARGIN) * max(mu_x, mu_y) * fz``.
RESULTANT_MARGIN = 0.035

# Load-law cap (dfz at 4 FNOMIN): keeps the peak coefficients' signs for the book's set.
_DFZ_MAX = 3.0
_KAPPA_MAX = 1.0e6
# Bounds that only keep every intermediate finite (slips / mu are squared; so is fz).
_MU_MIN, _MU_MAX = 1.0e-6, 1.0e3
_FZ_MAX = 1.0e12
_HALF_PI = 0.5 * math.pi
_TAN_MAX = math.tan(_HALF_PI)


class _Coef:
    """Per-parameter-set constants, computed once (attribute access on the frozen dataclass and
    the scalar products would otherwise be redone every 1 ms step)."""

    __slots__ = (
        "inv_fz0", "phx1", "phx2", "pdx1", "pdx2", "pkx1", "pkx2", "pkx3", "cx",
        "pex1", "pex2", "pex3", "pex4", "pvx1", "pvx2", "phy1", "phy2", "pdy1", "pdy2",
        "cy", "two_pky1_over_pky2_cy", "inv_pky2_fz0", "pey1", "pey2", "pey3", "pvy1", "pvy2",
        "rbx1", "rbx2", "cxa", "exa", "rhx1", "rby1", "rby2", "rby3", "cyk", "eyk", "rhy1",
        "rvy1", "rvy2", "rvy4", "rvy5", "rvy6", "abs_pky1_fz0", "inv_gxa0", "inv_gyk0",
    )

    def __init__(self, p: TyreParams) -> None:
        fz0 = p.fnomin_n
        self.inv_fz0 = 1.0 / fz0
        self.phx1, self.phx2 = p.phx1, p.phx2
        self.pdx1, self.pdx2 = p.pdx1, p.pdx2
        self.pkx1, self.pkx2, self.pkx3 = p.pkx1, p.pkx2, p.pkx3
        self.cx = p.pcx1
        self.pex1, self.pex2, self.pex3, self.pex4 = p.pex1, p.pex2, p.pex3, p.pex4
        self.pvx1, self.pvx2 = p.pvx1, p.pvx2
        self.phy1, self.phy2 = p.phy1, p.phy2
        self.pdy1, self.pdy2 = p.pdy1, p.pdy2
        self.cy = p.pcy1
        # Kya / Fz = 2 PKY1 / (PKY2 (1 + u^2)), u = Fz / (PKY2 FNOMIN): sin(2 atan u) written
        # algebraically, and Fz cancels in B = K / (C D), so no epsilon is needed at Fz = 0.
        self.two_pky1_over_pky2_cy = 2.0 * p.pky1 / (p.pky2 * p.pcy1)
        self.inv_pky2_fz0 = 1.0 / (p.pky2 * fz0)
        self.abs_pky1_fz0 = abs(p.pky1) * fz0
        self.pey1, self.pey2, self.pey3 = p.pey1, p.pey2, p.pey3
        self.pvy1, self.pvy2 = p.pvy1, p.pvy2
        self.rbx1, self.rbx2, self.cxa, self.exa, self.rhx1 = (
            p.rbx1, p.rbx2, p.rcx1, min(p.rex1, 1.0), p.rhx1)
        self.rby1, self.rby2, self.rby3, self.cyk, self.eyk, self.rhy1 = (
            p.rby1, p.rby2, p.rby3, p.rcy1, min(p.rey1, 1.0), p.rhy1)
        self.rvy1, self.rvy2, self.rvy4, self.rvy5, self.rvy6 = (
            p.rvy1, p.rvy2, p.rvy4, p.rvy5, p.rvy6)
        self._check()
        self.inv_gxa0 = _inverse_weight_poly(self.rbx1 * self.rhx1, self.cxa, self.exa)
        self.inv_gyk0 = _inverse_weight_poly(self.rby1 * self.rhy1, self.cyk, self.eyk)

    def _check(self) -> None:
        # The load laws are linear in dfz on [-1, _DFZ_MAX]: checking both ends suffices.
        for dfz in (-1.0, _DFZ_MAX):
            if self.pdx1 + self.pdx2 * dfz <= 0 or self.pkx1 + self.pkx2 * dfz <= 0:
                raise ValueError(
                    f"p: PDX1 + PDX2 dfz and PKX1 + PKX2 dfz must stay > 0 for fz in "
                    f"[0, {_DFZ_MAX + 1:g} FNOMIN] (fails at dfz = {dfz:g})")
            if (self.pdy1 + self.pdy2 * dfz) * self.pdy1 <= 0:
                raise ValueError(
                    f"p: PDY1 + PDY2 dfz must keep the sign of PDY1 for fz in "
                    f"[0, {_DFZ_MAX + 1:g} FNOMIN] (fails at dfz = {dfz:g})")
        # The combined-slip normalisers cos(C atan(B SH)) must stay well away from zero;
        # (1 - E) x + E atan(x) grows with |x|, so the largest |B| is the worst case.
        for name, b, c, e, sh in (("RCX1/RBX1/RHX1", self.rbx1, self.cxa, self.exa, self.rhx1),
                                  ("RCY1/RBY1/RHY1", self.rby1, self.cyk, self.eyk, self.rhy1)):
            x = abs(b * sh)
            if math.cos(c * math.atan((1.0 - e) * x + e * math.atan(x))) < 0.5:
                raise ValueError(f"p: combined-slip shift too large ({name})")


def _weight_exact(x: np.ndarray, c: float, e: float) -> np.ndarray:
    return np.cos(c * np.arctan((1.0 - e) * x + e * np.arctan(x)))


def _inverse_weight_poly(a: float, c: float, e: float) -> tuple[float, ...] | None:
    """Polynomial in ``w`` (highest power first) for ``1 / Gxa0`` (or ``1 / Gyk0``).

    The normaliser is ``G(a sqrt(w))`` with ``G(x) = cos(C atan((1 - E) x + E atan x))`` and
    ``w = cos^2(atan(RBX2 kappa))`` in (0, 1]; G is even in x, so ``1/G`` is analytic in w and,
    for the small shifts of real tyres (``|a| = 0.09`` for the book's set), a degree-4 fit is
    exact to rounding. That replaces an arctan and a cos per element (a tenth of the call).
    Returns None (compute exactly) where no degree up to 10 reaches 1e-14.
    """
    if a == 0.0:
        return None
    w = np.linspace(0.0, 1.0, 2001)
    exact = 1.0 / _weight_exact(a * np.sqrt(w), c, e)
    for deg in range(2, 11):
        fit = np.polynomial.Chebyshev.interpolate(
            lambda v: 1.0 / _weight_exact(a * np.sqrt(v), c, e), deg, domain=(0.0, 1.0))
        coef = fit.convert(kind=np.polynomial.Polynomial, domain=(0.0, 1.0),
                           window=(0.0, 1.0)).coef[::-1]
        if np.max(np.abs(np.polyval(coef, w) - exact)) < 1e-14:
            return tuple(float(v) for v in coef)
    return None


def _horner(coef: tuple[float, ...], w: np.ndarray) -> np.ndarray:
    out = coef[0] * w
    for v in coef[1:-1]:
        out += v
        out *= w
    out += coef[-1]
    return out


_COEF_CACHE: dict[int, tuple[TyreParams, _Coef]] = {}


def _coef(p: TyreParams) -> _Coef:
    # Keyed by id with the object held alive in the entry, so an id cannot be reused while
    # cached; hashing the frozen dataclass (about 50 fields) would cost more than the lookup.
    hit = _COEF_CACHE.get(id(p))
    if hit is not None and hit[0] is p:
        return hit[1]
    if not isinstance(p, TyreParams):
        raise TypeError(f"p: expected TyreParams, got {type(p).__name__}")
    if len(_COEF_CACHE) > 64:
        _COEF_CACHE.clear()
    c = _Coef(p)
    _COEF_CACHE[id(p)] = (p, c)
    return c


class TyreBatch:
    """Per-run tyres of a batch for :func:`tyre_forces`: run ``i`` (row ``i`` of the first axis
    of every array argument) has ``front[i]`` on wheels FL, FR and ``rear[i]`` on RL, RR (the
    last axis, of length 4, in the plant's wheel order), so a batch of cars with different
    tyres, or a tyre per axle, takes one call for all wheels.

    Only :data:`vehicle.batch_params.PER_RUN_TYRE_FIELDS` may differ between the tyres (they
    enter the law in arithmetic only; the rest decides its branches and cached polynomials).

    Parameters
    ----------
    front, rear : sequence of TyreParams
        One per run each.

    Raises
    ------
    ValueError
        If another field differs (the message names it and the run), or the lengths differ.
    """

    def __init__(self, front: Sequence[TyreParams], rear: Sequence[TyreParams]) -> None:
        front, rear = list(front), list(rear)
        if len(front) != len(rear):
            raise ValueError(f"rear: expected one tyre per run ({len(front)}), got {len(rear)}")
        self.n = len(front)
        self.coef = _merge([[f, f, r, r] for f, r in zip(front, rear, strict=True)], "tyres")


def _merge(rows: list[list[TyreParams]], name: str) -> _Coef:
    """One :class:`_Coef` whose numbers are arrays over ``rows`` (runs) and, where a run's
    entries differ, its columns (wheels): (n, 1) or (n, k)."""
    if not rows:
        raise ValueError(f"{name}: expected at least one TyreParams")
    first = rows[0][0]
    for i, row in enumerate(rows):
        for t in row:
            if t is first:
                continue
            for f in dataclasses.fields(TyreParams):
                if f.name not in PER_RUN_TYRE_FIELDS and getattr(t, f.name) != getattr(first,
                                                                                        f.name):
                    raise ValueError(
                        f"{name}[{i}].{f.name}: only {', '.join(PER_RUN_TYRE_FIELDS)} may "
                        f"differ within a batch; got {getattr(t, f.name)!r}, {name}[0] has "
                        f"{getattr(first, f.name)!r}")
    coefs = [[_coef(t) for t in row] for row in rows]
    merged = object.__new__(_Coef)
    for slot in _Coef.__slots__:
        values = [[getattr(c, slot) for c in row] for row in coefs]
        if not isinstance(values[0][0], float):
            # The polynomials and the branch switches are shared (checked above).
            setattr(merged, slot, values[0][0])
            continue
        # A number that differs becomes a column (n, 1) that broadcasts against the wheels,
        # or a row of wheels (n, k) where a run's wheels differ.
        cols = all(len(set(v)) == 1 for v in values)
        setattr(merged, slot, per_run([v[0] for v in values], column=True) if cols
                else per_run([np.array(v) for v in values]))
    return merged


def _finite(name: str, x: ArrayLike) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return x


def _friction(mu: ArrayLike) -> np.ndarray:
    mu = np.asarray(mu, dtype=np.float64)
    # min and max propagate NaN, which fails both comparisons: NaN, inf and range in one test.
    if not (mu.min() >= _MU_MIN and mu.max() <= _MU_MAX):
        bad = mu[~((mu >= _MU_MIN) & (mu <= _MU_MAX))].flat[0] if mu.ndim else mu
        raise ValueError(
            f"mu: expected road friction in [{_MU_MIN:g}, {_MU_MAX:g}] (> 0), got {float(bad)!r}")
    return mu


def _side(side: ArrayLike) -> np.ndarray | float:
    if isinstance(side, float | int) and (side == 1.0 or side == -1.0):  # the common case
        return float(side)
    side = np.asarray(side, dtype=np.float64)
    if not (np.abs(side) == 1.0).all():
        raise ValueError("side: expected +1 (right tyre) or -1 (left tyre)")
    return side


def _load(fz: np.ndarray, c: _Coef) -> tuple[np.ndarray, np.ndarray]:
    fz = np.minimum(np.maximum(fz, 0.0), _FZ_MAX)
    return fz, np.minimum(fz * c.inv_fz0 - 1.0, _DFZ_MAX)


def _mf(bx: np.ndarray, e: np.ndarray | float) -> np.ndarray:
    """Magic Formula inner argument ``atan(B x - E (B x - atan(B x)))``, written as
    ``(1 - E) B x + E atan(B x)`` so that no large terms cancel."""
    out = np.arctan(bx)
    out *= e
    out += (1.0 - e) * bx
    return np.arctan(out, out=out)


def tyre_forces(
    kappa: ArrayLike,
    alpha: ArrayLike,
    fz: ArrayLike,
    mu: ArrayLike,
    p: TyreParams | TyreBatch,
    side: ArrayLike = 1.0,
    *,
    alpha_is_tangent: bool = False,
    check_inputs: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Combined-slip longitudinal and lateral force (N) in the wheel frame.

    Parameters
    ----------
    kappa : array_like
        Longitudinal slip ``(omega R - v_x) / |v_x|`` (1).
    alpha : array_like
        Slip angle (rad), ``tan(alpha) = v_y / |v_x|`` at the wheel.
    fz : array_like
        Wheel load (N); ``<= 0`` gives zero force.
    mu : array_like
        Road friction (1), > 0; 1.0 is the road the tyre was measured on.
    p : TyreParams or TyreBatch
        Magic Formula coefficients; a :class:`TyreBatch` gives each row (first axis) of the
        inputs its own front and rear tyre (last axis: the four wheels).
    side : array_like, default 1.0
        +1 for a right-side tyre, -1 for a left-side (mirrored) tyre.
    alpha_is_tangent : bool, default False
        ``alpha`` holds ``tan(alpha) = v_y / |v_x|`` (1) instead of the angle: the plant's
        transient slip state is that tangent, and this spares an arctan and a tan per call.
    check_inputs : bool, default True
        Validate the inputs (finite, ``mu`` in range, ``side`` +-1). The plant, whose inputs
        are its own state and which checks that state for finiteness itself, turns this off
        on its per-step path; callers with outside data should leave it on.

    Returns
    -------
    fx, fy : ndarray
        Longitudinal force (N, + forward) and lateral force (N, + left), float64, in the
        broadcast shape of the inputs.

    Raises
    ------
    ValueError
        A NaN or infinite input (the message names it), ``mu`` outside [1e-6, 1e3] (so
        ``mu <= 0``), or ``side`` not +-1.
    """
    if check_inputs:
        kappa = _finite("kappa", kappa)
        alpha = _finite("alpha", alpha)
        fz = _finite("fz", fz)
        mu = _friction(mu)
        side = _side(side)
    c = p.coef if isinstance(p, TyreBatch) else _coef(p)
    # The in-place steps below need kappa, alpha and fz at the full broadcast shape, and at
    # least 1-d (ufuncs turn 0-d results into scalars, which take no out=).
    shape = np.broadcast(kappa, alpha, fz, mu, side).shape
    work = shape or (1,)
    if kappa.shape != work:
        kappa = np.broadcast_to(kappa, work)
    if alpha.shape != work:
        alpha = np.broadcast_to(alpha, work)
    if fz.shape != work:
        fz = np.broadcast_to(fz, work)

    # (np.clip costs twice as much as the two ufuncs.)
    k = np.minimum(kappa, _KAPPA_MAX)
    np.maximum(k, -_KAPPA_MAX, out=k)
    t = alpha * side  # left tyres: mirrored slip angle
    if alpha_is_tangent:
        # tan(pi/2 - eps) in the angle branch is ~1.6e16; the same bound keeps it finite here.
        np.minimum(t, _TAN_MAX, out=t)
        np.maximum(t, -_TAN_MAX, out=t)
    else:
        np.minimum(t, _HALF_PI, out=t)
        np.maximum(t, -_HALF_PI, out=t)
        np.tan(t, out=t)  # the book's alpha*
    fz, dfz = _load(fz, c)
    mufz = mu * fz

    # Longitudinal, pure slip (book 4.E9-4.E18).
    kx = c.phx1 + c.phx2 * dfz
    kx *= mu  # SHx, scaled for similarity (see the module notes)
    kx += k
    mux = c.pdx1 + c.pdx2 * dfz
    bx = (c.pkx1 + c.pkx2 * dfz) * np.exp(c.pkx3 * dfz)
    bx /= (c.cx * mux) * mu
    ex = c.pex1 + dfz * (c.pex2 + c.pex3 * dfz)
    if c.pex4:
        ex *= 1.0 - c.pex4 * np.sign(kx)
    np.minimum(ex, 1.0, out=ex)
    bx *= kx
    fx = np.sin(c.cx * _mf(bx, ex))
    mux *= mufz  # now Dx
    fx *= mux
    if c.pvx1 or c.pvx2:
        fx += mufz * (c.pvx1 + c.pvx2 * dfz)

    # Lateral, pure slip (book 4.E19-4.E30), zero camber.
    ay = c.phy1 + c.phy2 * dfz
    ay *= mu  # SHy
    ay += t
    muy = c.pdy1 + c.pdy2 * dfz  # signed, sign of PDY1
    u = fz * c.inv_pky2_fz0
    u *= u
    u += 1.0
    u *= muy
    u *= mu
    by = np.divide(c.two_pky1_over_pky2_cy, u, out=u)
    ey = c.pey1 + c.pey2 * dfz
    if c.pey3:
        ey *= 1.0 - c.pey3 * np.sign(ay)
    np.minimum(ey, 1.0, out=ey)
    by *= ay
    fy = np.sin(c.cy * _mf(by, ey))
    dy = muy * mufz
    fy *= dy
    if c.pvy1 or c.pvy2:
        fy += mufz * (c.pvy1 + c.pvy2 * dfz)

    # Combined slip sees the slips divided by mu (similarity, see the module notes).
    inv_mu = 1.0 / mu
    k *= inv_mu
    t *= inv_mu

    # Combined slip, longitudinal weight Gxa (book 4.E50-4.E57).
    b = c.rbx2 * k
    b *= b
    b += 1.0
    g0 = _normaliser(b, c.inv_gxa0, c.rbx1 * c.rhx1, c.cxa, c.exa)
    np.sqrt(b, out=b)
    b = np.divide(c.rbx1, b, out=b)  # RBX1 cos(atan(RBX2 kappa))
    g = _weight(b * (t + c.rhx1), c.cxa, c.exa)
    if g0 is not None:
        g *= g0
    fx *= g

    # Combined slip, lateral weight Gyk and kappa-induced side force SVyk (4.E58-4.E67).
    b = t - c.rby3
    b *= c.rby2
    b *= b
    b += 1.0
    g0 = _normaliser(b, c.inv_gyk0, c.rby1 * c.rhy1, c.cyk, c.eyk)
    np.sqrt(b, out=b)
    b = np.divide(c.rby1, b, out=b)  # RBY1 cos(atan(RBY2 (alpha* - RBY3)))
    g = _weight(b * (k + c.rhy1), c.cyk, c.eyk)
    if g0 is not None:
        g *= g0
    fy *= g
    if c.rvy1 or c.rvy2:
        s = c.rvy4 * t
        s *= s
        s += 1.0
        np.sqrt(s, out=s)
        dy *= c.rvy1 + c.rvy2 * dfz
        dy /= s  # DVyk
        s = np.arctan(c.rvy6 * k, out=s)
        s *= c.rvy5
        np.sin(s, out=s)
        s *= dy
        fy += s
    fy *= side
    if not shape:
        return fx.reshape(()), fy.reshape(())
    return fx, fy


def _normaliser(s: np.ndarray, poly: tuple[float, ...] | None, a: float, c: float,
                e: float) -> np.ndarray | None:
    """``1 / G0`` from ``s = 1 + (RB2 slip)^2``: the cached polynomial in ``w = 1/s``, else
    exactly; None where the shift is zero (G0 = 1)."""
    if a == 0.0:
        return None
    w = np.divide(1.0, s)
    if poly is not None:
        return _horner(poly, w)
    np.sqrt(w, out=w)
    w *= a
    return np.divide(1.0, _weight(w, c, e), out=w)


def _weight(x: np.ndarray, c: float, e: float) -> np.ndarray:
    """``cos(C atan(x - E (x - atan x)))`` clipped at 0 (see the module notes)."""
    if e:
        y = _mf(x, e)
    else:
        y = np.arctan(x, out=x)
    y *= c
    np.cos(y, out=y)
    return np.maximum(y, 0.0, out=y)


def cornering_stiffness(fz: ArrayLike, p: TyreParams) -> np.ndarray:
    """Cornering stiffness ``|dFy/dalpha|`` at zero slip (N/rad), positive.

    This is the Magic Formula's ``|Kya| = |PKY1| FNOMIN sin(2 atan(Fz / (PKY2 FNOMIN)))``, the
    slope at the zero of the shifted slip ``alpha* + SHy = 0``; the slope at ``alpha = 0`` is
    lower by a relative ``O((By SHy)^2)``: 0.05 % at 4 kN, 0.17 % at 1 kN, on every road (see
    the similarity law in the module notes). Not scaled by ``mu``.

    Parameters
    ----------
    fz : array_like
        Wheel load (N); ``<= 0`` gives 0.
    p : TyreParams
        Magic Formula coefficients.

    Returns
    -------
    ndarray
        Cornering stiffness (N/rad), float64, shape of ``fz``.
    """
    fz = np.minimum(np.maximum(_finite("fz", fz), 0.0), _FZ_MAX)
    c = _coef(p)
    u = fz * c.inv_pky2_fz0
    return np.asarray(c.abs_pky1_fz0 * 2.0 * u / (1.0 + u * u))


def longitudinal_slip_stiffness(fz: ArrayLike, p: TyreParams) -> np.ndarray:
    """Longitudinal slip stiffness ``dFx/dkappa`` at zero slip (N per unit slip), positive.

    ``Kxk = Fz (PKX1 + PKX2 dfz) exp(PKX3 dfz)``, the slope at ``kappa + SHx = 0`` (at
    ``kappa = 0`` the slope is 0.12 % lower at 4 kN, 0.24 % at 1 kN). Not scaled by ``mu``.

    Parameters
    ----------
    fz : array_like
        Wheel load (N); ``<= 0`` gives 0.
    p : TyreParams
        Magic Formula coefficients.

    Returns
    -------
    ndarray
        Slip stiffness (N), float64, shape of ``fz``.
    """
    c = _coef(p)
    fz, dfz = _load(_finite("fz", fz), c)
    return np.asarray(fz * (c.pkx1 + c.pkx2 * dfz) * np.exp(c.pkx3 * dfz))


def peak_friction(
    fz: ArrayLike, p: TyreParams, mu: ArrayLike = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Peak friction coefficients ``(mu_x, mu_y) = (Dx / Fz, |Dy| / Fz)`` at pure slip.

    The vertical shift SVy moves the pure-slip lateral peak to ``|Dy| + SVy`` on one side of
    ``alpha = 0`` and ``|Dy| - SVy`` on the other; ``mu_y`` is their mean.

    Parameters
    ----------
    fz : array_like
        Wheel load (N); ``<= 0`` gives the coefficients at zero load.
    p : TyreParams
        Magic Formula coefficients.
    mu : array_like, default 1.0
        Road friction (1), > 0.

    Returns
    -------
    mu_x, mu_y : ndarray
        Peak coefficients (1), positive, float64, broadcast shape of ``fz`` and ``mu``.
    """
    c = _coef(p)
    mu = _friction(mu)
    _, dfz = _load(_finite("fz", fz), c)
    mux = (c.pdx1 + c.pdx2 * dfz) * mu
    muy = np.abs(c.pdy1 + c.pdy2 * dfz) * mu
    return np.asarray(mux), np.asarray(muy)
