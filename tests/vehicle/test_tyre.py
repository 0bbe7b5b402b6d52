"""Physics tests of the truth plant's Magic Formula tyre (vehicle.tyre)."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import minimize_scalar

import vehicle.tyre as tyre_module
from vehicle.params import load_vehicle
from vehicle.tyre import (
    RESULTANT_MARGIN,
    cornering_stiffness,
    longitudinal_slip_stiffness,
    peak_friction,
    tyre_forces,
)

P = load_vehicle().tyre
FZ0 = P.fnomin_n
ROADS = (0.3, 0.5, 0.85, 1.0)  # the reference study's friction levels


def _pure_peak(f, lo: float, hi: float) -> float:
    """Max of ``f`` on [lo, hi]: a fine grid, then a bounded refinement around the best point."""
    x = np.linspace(lo, hi, 4001)
    i = int(np.argmax(f(x)))
    a, b = x[max(i - 1, 0)], x[min(i + 1, x.size - 1)]
    res = minimize_scalar(lambda s: -float(f(s)), bounds=(a, b), method="bounded",
                          options={"xatol": 1e-12})
    return max(-res.fun, float(f(x[i])))


def _fd(f, x0: float, h: float = 1e-6) -> float:
    return float((f(x0 + h) - f(x0 - h)) / (2.0 * h))


# ---------------------------------------------------------------------------------------------
# An independent scalar transcription of the book's equations (Pacejka, 2nd ed., 4.E1-4.E67,
# zero camber), with the variants the module documents: lambda_mu on D, SV and SH, combined
# slip at kappa/mu and alpha*/mu, weights clipped at 0, load laws capped at 4 FNOMIN. It uses
# none of the module's algebraic shortcuts (sin(2 atan u), cos(atan x), B with Fz cancelled).


def _sgn(x: float) -> float:
    return math.copysign(1.0, x) if x else 0.0


def _mf_arg(b: float, x: float, e: float) -> float:
    return b * x - e * (b * x - math.atan(b * x))


def _reference(kappa, alpha, fz, mu, p, side):
    if fz <= 0:
        return 0.0, 0.0
    ta = math.tan(max(-math.pi / 2, min(math.pi / 2, side * alpha)))
    fz0 = p.fnomin_n
    dfz = min((fz - fz0) / fz0, 3.0)
    # Longitudinal, pure slip.
    kx = kappa + (p.phx1 + p.phx2 * dfz) * mu
    dx = (p.pdx1 + p.pdx2 * dfz) * mu * fz
    ex = min((p.pex1 + p.pex2 * dfz + p.pex3 * dfz**2) * (1 - p.pex4 * _sgn(kx)), 1.0)
    kxk = fz * (p.pkx1 + p.pkx2 * dfz) * math.exp(p.pkx3 * dfz)
    bx = kxk / (p.pcx1 * dx)
    fx0 = dx * math.sin(p.pcx1 * math.atan(_mf_arg(bx, kx, ex))) + fz * (
        p.pvx1 + p.pvx2 * dfz) * mu
    # Lateral, pure slip.
    ay = ta + (p.phy1 + p.phy2 * dfz) * mu
    muy = (p.pdy1 + p.pdy2 * dfz) * mu
    dy = muy * fz
    ey = min((p.pey1 + p.pey2 * dfz) * (1 - p.pey3 * _sgn(ay)), 1.0)
    kya = p.pky1 * fz0 * math.sin(2 * math.atan(fz / (p.pky2 * fz0)))
    by = kya / (p.pcy1 * dy)
    fy0 = dy * math.sin(p.pcy1 * math.atan(_mf_arg(by, ay, ey))) + fz * (
        p.pvy1 + p.pvy2 * dfz) * mu
    # Combined slip.
    kn, an = kappa / mu, ta / mu
    bxa = p.rbx1 * math.cos(math.atan(p.rbx2 * kn))
    exa = min(p.rex1, 1.0)
    gxa0 = math.cos(p.rcx1 * math.atan(_mf_arg(bxa, p.rhx1, exa)))
    gxa = math.cos(p.rcx1 * math.atan(_mf_arg(bxa, an + p.rhx1, exa))) / gxa0
    byk = p.rby1 * math.cos(math.atan(p.rby2 * (an - p.rby3)))
    eyk = min(p.rey1, 1.0)
    gyk0 = math.cos(p.rcy1 * math.atan(_mf_arg(byk, p.rhy1, eyk)))
    gyk = math.cos(p.rcy1 * math.atan(_mf_arg(byk, kn + p.rhy1, eyk))) / gyk0
    dvyk = muy * fz * (p.rvy1 + p.rvy2 * dfz) * math.cos(math.atan(p.rvy4 * an))
    svyk = dvyk * math.sin(p.rvy5 * math.atan(p.rvy6 * kn))
    return max(gxa, 0.0) * fx0, side * (max(gyk, 0.0) * fy0 + svyk)


# Variants that take the module's other branches: every optional term on; every shift off;
# combined-slip shifts too large for the cached normaliser polynomial (computed exactly).
P_FULL = dataclasses.replace(P, pex4=0.08, pvx1=0.01, pvx2=-0.004, rex1=0.3, rey1=-0.4)
P_NO_SHIFTS = dataclasses.replace(P, phx1=0.0, phx2=0.0, phy1=0.0, phy2=0.0, pvy1=0.0,
                                  pvy2=0.0, pey3=0.0, rhx1=0.0, rhy1=0.0, rvy1=0.0, rvy2=0.0)
P_BIG_SHIFTS = dataclasses.replace(P, rhx1=0.1, rhy1=0.15, rex1=0.2)


def test_normaliser_polynomial_is_used_only_where_exact():
    assert tyre_module._coef(P).inv_gxa0 is not None
    assert tyre_module._coef(P).inv_gyk0 is not None
    assert tyre_module._coef(P_BIG_SHIFTS).inv_gxa0 is None


@pytest.mark.parametrize("p", [P, P_FULL, P_NO_SHIFTS, P_BIG_SHIFTS],
                         ids=["book", "all-terms", "no-shifts", "big-shifts"])
def test_matches_scalar_transcription_of_the_book(p):
    rng = np.random.default_rng(7)
    n = 400
    kappa = np.concatenate([rng.normal(0, 0.1, n // 2), rng.uniform(-5, 5, n // 2)])
    alpha = np.concatenate([rng.normal(0, 0.1, n // 2), rng.uniform(-1.5, 1.5, n // 2)])
    fz = rng.uniform(0, 14000, n)
    fz[:5] = (0.0, -10.0, 1e-3, 16000.0, 30000.0)
    mu = rng.uniform(0.1, 1.2, n)
    side = rng.choice([-1.0, 1.0], n)
    fx, fy = tyre_forces(kappa, alpha, fz, mu, p, side)
    points = zip(kappa, alpha, fz, mu, side, strict=True)
    ref = np.array([_reference(*map(float, x[:4]), p, float(x[4])) for x in points])
    np.testing.assert_allclose(fx, ref[:, 0], rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(fy, ref[:, 1], rtol=1e-9, atol=1e-8)


# ---------------------------------------------------------------------------------------------
# Stiffness and peak friction against the published figures.


@pytest.mark.parametrize("fz", [1000.0, 2000.0, 4000.0, 6000.0, 8000.0])
def test_cornering_stiffness_is_the_analytic_figure_and_the_force_slope(fz):
    analytic = abs(P.pky1) * FZ0 * math.sin(2 * math.atan(fz / (P.pky2 * FZ0)))
    assert cornering_stiffness(fz, P) == pytest.approx(analytic, rel=1e-12)
    # Slope of the force law at the zero of the shifted slip, tan(alpha) = -SHy.
    shy = P.phy1 + P.phy2 * (fz - FZ0) / FZ0
    a0 = -math.atan(shy)
    slope = _fd(lambda a: tyre_forces(0.0, a, fz, 1.0, P)[1], a0)
    assert -slope == pytest.approx(analytic * (1 + shy**2), rel=1e-7)
    # At alpha = 0 itself the offset costs a relative O((By SHy)^2), stated as < 0.3 %.
    slope0 = _fd(lambda a: tyre_forces(0.0, a, fz, 1.0, P)[1], 0.0)
    assert -slope0 == pytest.approx(analytic, rel=3e-3)


def test_cornering_stiffness_at_4kn_is_about_46_kn_per_rad():
    # DESIGN.md: "At 4 kN this tyre has about 46 kN/rad cornering stiffness".
    assert cornering_stiffness(4000.0, P) == pytest.approx(46.0e3, rel=0.01)


@pytest.mark.parametrize("fz", [1000.0, 4000.0, 8000.0])
def test_longitudinal_slip_stiffness_is_the_analytic_figure_and_the_force_slope(fz):
    dfz = (fz - FZ0) / FZ0
    analytic = fz * (P.pkx1 + P.pkx2 * dfz) * math.exp(P.pkx3 * dfz)
    assert longitudinal_slip_stiffness(fz, P) == pytest.approx(analytic, rel=1e-12)
    k0 = -(P.phx1 + P.phx2 * dfz)
    slope = _fd(lambda k: tyre_forces(k, 0.0, fz, 1.0, P)[0], k0)
    assert slope == pytest.approx(analytic, rel=1e-7)
    assert longitudinal_slip_stiffness(4000.0, P) == pytest.approx(P.pkx1 * FZ0)


def test_peak_friction_at_fnomin_is_the_published_figure():
    mux, muy = peak_friction(4000.0, P)
    assert muy == pytest.approx(0.99, abs=1e-12)  # DESIGN.md: peak mu_y about 0.99
    assert mux == pytest.approx(1.21, abs=1e-12)
    # Load sensitivity: lighter tyres grip relatively more (PDX2, PDY2 with dfz).
    mux2, muy2 = peak_friction(8000.0, P)
    assert mux2 < mux and muy2 < muy


@pytest.mark.parametrize("fz", [1000.0, 4000.0, 8000.0])
def test_pure_slip_peaks_match_peak_friction(fz):
    mux, muy = peak_friction(fz, P)
    dfz = (fz - FZ0) / FZ0
    svy = fz * (P.pvy1 + P.pvy2 * dfz)

    def abs_fy(a):
        return np.abs(tyre_forces(0.0, a, fz, 1.0, P)[1])

    # SVy lifts the peak on one side of alpha = 0 and lowers it on the other; D is the mean.
    left = _pure_peak(abs_fy, -1.2, 0.0)
    right = _pure_peak(abs_fy, 0.0, 1.2)
    assert left == pytest.approx(muy * fz + svy, rel=1e-9)
    assert right == pytest.approx(muy * fz - svy, rel=1e-9)
    assert 0.5 * (left + right) / fz == pytest.approx(muy, rel=1e-9)
    # The pure longitudinal force peaks at Dx on both sides (SVx = 0 for this tyre).
    for lo, hi in ((0.0, 1.0), (-1.0, 0.0)):
        peak = _pure_peak(lambda k: np.abs(tyre_forces(k, 0.0, fz, 1.0, P)[0]), lo, hi)
        assert peak / fz == pytest.approx(mux, rel=1e-9)


# ---------------------------------------------------------------------------------------------
# Road friction.


@pytest.mark.parametrize("mu", ROADS)
def test_peak_forces_scale_with_mu_and_small_slip_slope_does_not(mu):
    fz = 4000.0

    def peaks(m):
        fy = _pure_peak(lambda a: np.abs(tyre_forces(0.0, a, fz, m, P)[1]), -1.2, 1.2)
        fx = _pure_peak(lambda k: np.abs(tyre_forces(k, 0.0, fz, m, P)[0]), -1.0, 1.0)
        return fx, fy

    fx1, fy1 = peaks(1.0)
    fx, fy = peaks(mu)
    assert fx == pytest.approx(mu * fx1, rel=1e-9)
    assert fy == pytest.approx(mu * fy1, rel=1e-9)
    mux, muy = peak_friction(fz, P, mu)
    assert mux == pytest.approx(mu * 1.21) and muy == pytest.approx(mu * 0.99)

    slope_y = _fd(lambda a: tyre_forces(0.0, a, fz, mu, P)[1], 0.0)
    slope_x = _fd(lambda k: tyre_forces(k, 0.0, fz, mu, P)[0], 0.0)
    assert -slope_y == pytest.approx(cornering_stiffness(fz, P), rel=3e-3)
    assert slope_x == pytest.approx(longitudinal_slip_stiffness(fz, P), rel=3e-3)
    assert slope_y == pytest.approx(_fd(lambda a: tyre_forces(0.0, a, fz, 1.0, P)[1], 0.0),
                                    rel=1e-7)


def test_friction_is_a_similarity_law():
    # F(kappa, alpha*; mu) = mu F(kappa/mu, alpha*/mu; 1) for the whole combined-slip field.
    rng = np.random.default_rng(3)
    kappa = rng.normal(0, 0.2, 300)
    alpha = rng.normal(0, 0.2, 300)
    fz = rng.uniform(500, 9000, 300)
    side = rng.choice([-1.0, 1.0], 300)
    for mu in ROADS + (0.1,):
        fx, fy = tyre_forces(kappa, alpha, fz, mu, P, side)
        gx, gy = tyre_forces(kappa / mu, np.arctan(np.tan(alpha) / mu), fz, 1.0, P, side)
        np.testing.assert_allclose(fx, mu * gx, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fy, mu * gy, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# Signs and mirror symmetry.


def test_lateral_force_opposes_slip_angle_in_pure_slip():
    # Below |alpha| ~ 1e-3 the ply-steer/conicity offset (about 42 N) dominates; beyond, the
    # force must oppose the sliding for every load and road.
    a = np.concatenate([-np.geomspace(0.005, np.pi / 2, 200), np.geomspace(0.005, np.pi / 2, 200)])
    for side in (1.0, -1.0):
        for mu in ROADS:
            for fz in (500.0, 4000.0, 12000.0):
                _, fy = tyre_forces(0.0, a, fz, mu, P, side)
                assert np.all(fy * a < 0)


def test_longitudinal_force_follows_slip():
    k = np.concatenate([-np.geomspace(0.01, 1e3, 200), np.geomspace(0.01, 1e3, 200)])[:, None]
    a = np.linspace(-0.5, 0.5, 41)[None, :]  # times mu: the weight Gxa is positive here
    for side in (1.0, -1.0):
        for mu in ROADS:
            fx, _ = tyre_forces(k, a * mu, 4000.0, mu, P, side)
            assert np.all(fx * k > 0)
    # Beyond ~32 deg the weight is clipped at 0: the force vanishes, it never reverses.
    fx, _ = tyre_forces(k, np.linspace(-1.5, 1.5, 61)[None, :], 4000.0, 1.0, P)
    assert np.all(fx * k >= 0)
    assert np.any(fx == 0)


def test_zero_slip_gives_only_the_shift_forces():
    fx, fy = tyre_forces(0.0, 0.0, FZ0, 1.0, P)
    # Kxk SHx and Kya SHy + SVy at FNOMIN (module notes: about -172 N and +42 N).
    assert fx == pytest.approx(P.pkx1 * FZ0 * P.phx1, rel=1e-3)
    assert fy == pytest.approx(-cornering_stiffness(FZ0, P) * P.phy1 + P.pvy1 * FZ0, rel=1e-3)


def test_mirror_symmetry_of_left_and_right_tyres():
    rng = np.random.default_rng(11)
    kappa = rng.normal(0, 0.3, 500)
    alpha = rng.normal(0, 0.3, 500)
    fz = rng.uniform(0, 10000, 500)
    mu = rng.uniform(0.1, 1.2, 500)
    fx_r, fy_r = tyre_forces(kappa, alpha, fz, mu, P, side=1.0)
    fx_l, fy_l = tyre_forces(kappa, -alpha, fz, mu, P, side=-1.0)
    np.testing.assert_array_equal(fy_l, -fy_r)
    np.testing.assert_array_equal(fx_l, fx_r)


@pytest.mark.parametrize("kappa", [0.0, 0.05, -0.3])
def test_symmetric_pair_has_no_net_side_force_at_zero_slip_angle(kappa):
    _, fy_r = tyre_forces(kappa, 0.0, 4000.0, 1.0, P, side=1.0)
    _, fy_l = tyre_forces(kappa, 0.0, 4000.0, 1.0, P, side=-1.0)
    assert abs(fy_r) > 10.0  # a single tyre is handed (ply-steer, conicity, SVyk) ...
    assert fy_r + fy_l == 0.0  # ... the mirrored pair is not


# ---------------------------------------------------------------------------------------------
# Combined slip.


def _axle_fy(kappa, alpha, fz, mu):
    # A left/right pair at the same slips: the handed terms (SVyk) cancel, the weights remain.
    return (tyre_forces(kappa, alpha, fz, mu, P, 1.0)[1]
            + tyre_forces(kappa, alpha, fz, mu, P, -1.0)[1])


@pytest.mark.parametrize("mu", [0.3, 1.0])
@pytest.mark.parametrize("alpha", [0.01, 0.05, 0.1, 0.2, 0.5])
def test_lateral_force_falls_as_longitudinal_slip_grows(alpha, mu):
    fz = 4000.0
    kp = np.linspace(0.02, 3.0, 600) * mu  # from beyond the RHY1 offset out to a spinning wheel
    f0 = abs(_axle_fy(0.0, alpha, fz, mu))
    for sign in (1.0, -1.0):
        f = np.abs(_axle_fy(sign * kp, alpha, fz, mu))
        d = np.diff(f)
        assert f[0] < f0
        assert np.all(d <= 0) and np.all(d[f[1:] > 0] < 0)
        assert f[-1] < 0.3 * f0  # friction spent on the longitudinal force
    # A single tyre follows the same trend where its kappa-induced side force SVyk (handed,
    # about 200 N at most) is small against the slip-angle force.
    if abs(f0) > 2000.0:
        for sign in (1.0, -1.0):
            _, fy = tyre_forces(sign * np.array([0.0, 0.2, 0.5, 1.0]) * mu, alpha, fz, mu, P)
            assert np.all(np.diff(np.abs(fy)) < 0)


@pytest.mark.parametrize("kappa", [0.05, 0.15, -0.15, -1.0])
def test_longitudinal_force_falls_as_slip_angle_grows(kappa):
    a = np.linspace(0.02, 0.55, 200)
    for sign in (1.0, -1.0):
        fx, _ = tyre_forces(kappa, sign * a, 4000.0, 1.0, P)
        assert np.all(np.diff(np.abs(fx)) < 0)


@pytest.mark.parametrize("fz", [500.0, 4000.0, 10000.0])
@pytest.mark.parametrize("mu", [0.3, 1.0])
def test_combined_resultant_stays_near_the_pure_slip_peak(fz, mu):
    k = np.concatenate([-np.geomspace(1e-4, 10, 300), [0], np.geomspace(1e-4, 10, 300)])
    a = np.concatenate([-np.geomspace(1e-4, 1.5, 300), [0], np.geomspace(1e-4, 1.5, 300)])
    for side in (1.0, -1.0):
        fx_pure, _ = tyre_forces(k, 0.0, fz, mu, P, side)
        _, fy_pure = tyre_forces(0.0, a, fz, mu, P, side)
        peak = max(np.abs(fx_pure).max(), np.abs(fy_pure).max())
        fx, fy = tyre_forces(k[:, None], a[None, :], fz, mu, P, side)
        ratio = np.hypot(fx, fy).max() / peak
        # Small: the book's weights allow ~1.2 % at FNOMIN (module notes).
        assert 1.0 <= ratio <= 1.0 + RESULTANT_MARGIN


@settings(max_examples=150, deadline=None)
@given(
    kappa=arrays(np.float64, 32, elements=st.floats(-1e3, 1e3)),
    alpha=arrays(np.float64, 32, elements=st.floats(-np.pi / 2, np.pi / 2)),
    fz=arrays(np.float64, 32, elements=st.floats(0.0, 12000.0)),
    mu=arrays(np.float64, 32, elements=st.floats(0.1, 1.2)),
    side=st.sampled_from([1.0, -1.0]),
)
def test_forces_are_finite_and_bounded_by_friction(kappa, alpha, fz, mu, side):
    fx, fy = tyre_forces(kappa, alpha, fz, mu, P, side)
    assert np.isfinite(fx).all() and np.isfinite(fy).all()
    mux, muy = peak_friction(fz, P, mu)
    bound = (1.0 + RESULTANT_MARGIN) * np.maximum(mux, muy) * fz
    assert np.all(np.hypot(fx, fy) <= bound * (1 + 1e-12))


# ---------------------------------------------------------------------------------------------
# Edge cases, inputs, shapes.


def test_zero_and_negative_load_give_zero_force_without_warnings():
    fz = np.array([0.0, -1.0, -5000.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for kappa, alpha in ((0.1, 0.1), (-1e3, np.pi / 2), (1e3, -np.pi / 2), (0.0, 0.0)):
            fx, fy = tyre_forces(kappa, alpha, fz, 0.5, P, -1.0)
            assert np.all(fx == 0) and np.all(fy == 0)
        assert np.all(cornering_stiffness(fz, P) == 0)
        assert np.all(longitudinal_slip_stiffness(fz, P) == 0)
        mux, muy = peak_friction(fz, P)
        assert np.all(mux > 0) and np.all(muy > 0)


def test_extreme_finite_inputs_stay_finite_without_warnings():
    big = np.array([-1e300, -1e6, -1e3, 1e3, 1e6, 1e300])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fx, fy = tyre_forces(big[:, None], big[None, :], 1e300, 1e-6, P)
        assert np.isfinite(fx).all() and np.isfinite(fy).all()
        fx, fy = tyre_forces(big[:, None], big[None, :], 1e-300, 1e3, P)
        assert np.isfinite(fx).all() and np.isfinite(fy).all()


def test_loads_above_four_fnomin_hold_the_load_laws():
    mux, muy = peak_friction(np.array([16000.0, 40000.0]), P)
    assert mux[0] == mux[1] and muy[0] == muy[1] and muy[0] > 0.3
    fx, _ = tyre_forces(0.1, 0.0, np.array([16000.0, 40000.0]), 1.0, P)
    assert fx[1] / 40000.0 == pytest.approx(fx[0] / 16000.0, rel=1e-12)


@pytest.mark.parametrize("name", ["kappa", "alpha", "fz", "mu"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_is_named(name, bad):
    args = {"kappa": np.zeros(3), "alpha": np.zeros(3), "fz": np.full(3, 4000.0),
            "mu": np.ones(3)}
    args[name] = args[name].copy()
    args[name][1] = bad
    with pytest.raises(ValueError, match=rf"^{name}:"):
        tyre_forces(args["kappa"], args["alpha"], args["fz"], args["mu"], P)
    if name in ("fz", "mu"):
        with pytest.raises(ValueError, match=rf"^{name}:"):
            peak_friction(args["fz"], P, args["mu"])


@pytest.mark.parametrize("mu", [0.0, -0.5, 1e-9, 1e4])
def test_road_friction_out_of_range_raises(mu):
    with pytest.raises(ValueError, match=r"^mu:"):
        tyre_forces(0.1, 0.1, 4000.0, mu, P)
    with pytest.raises(ValueError, match=r"^mu:"):
        peak_friction(4000.0, P, mu)


def test_bad_side_and_params_raise():
    with pytest.raises(ValueError, match=r"^side:"):
        tyre_forces(0.1, 0.1, 4000.0, 1.0, P, side=0.0)
    with pytest.raises(TypeError, match=r"^p:"):
        tyre_forces(0.1, 0.1, 4000.0, 1.0, object())
    # A set whose lateral peak coefficient changes sign inside the load range is refused.
    with pytest.raises(ValueError, match=r"^p:"):
        cornering_stiffness(4000.0, dataclasses.replace(P, pdy2=0.5))


def test_shapes_dtypes_and_inputs_untouched():
    kappa = np.linspace(-0.2, 0.2, 4, dtype=np.float32)
    alpha = np.full((440, 1), 0.05)
    fz = np.array([4200.0, 4100.0, 3000.0, 2900.0])
    mu = np.full((440, 1), 0.85)
    side = np.array([-1.0, 1.0, -1.0, 1.0])
    copies = [x.copy() for x in (kappa, alpha, fz, mu, side)]
    fx, fy = tyre_forces(kappa, alpha, fz, mu, P, side)
    assert fx.shape == fy.shape == (440, 4)
    assert fx.dtype == fy.dtype == np.float64
    for x, c in zip((kappa, alpha, fz, mu, side), copies, strict=True):
        np.testing.assert_array_equal(x, c)
    # mu carries the largest shape: the result still broadcasts over it.
    fx, _ = tyre_forces(0.1, 0.0, 4000.0, np.array([0.3, 1.0]), P)
    assert fx.shape == (2,) and fx[0] < fx[1]
    fx, fy = tyre_forces(0.1, 0.05, 4000.0, 1.0, P)
    assert isinstance(fx, np.ndarray) and fx.shape == () and np.isfinite(fy)
    assert cornering_stiffness(np.zeros((2, 3)), P).shape == (2, 3)


def test_params_cache_follows_the_params_object():
    stiffer = dataclasses.replace(P, pky1=2 * P.pky1)
    assert cornering_stiffness(4000.0, stiffer) == pytest.approx(
        2 * cornering_stiffness(4000.0, P))
    _, fy = tyre_forces(0.0, 0.01, 4000.0, 1.0, stiffer)
    _, fy1 = tyre_forces(0.0, 0.01, 4000.0, 1.0, P)
    assert abs(fy) > 1.5 * abs(fy1)


def test_tangent_slip_input_equals_angle_input():
    """``alpha_is_tangent`` (the plant's slip state) gives the angle form's forces."""
    p = load_vehicle().tyre
    alpha = np.linspace(-1.5, 1.5, 61)
    kappa = np.linspace(-0.5, 0.5, 61)
    fz = np.full(61, 4200.0)
    for side in (-1.0, 1.0):
        a = tyre_forces(kappa, alpha, fz, 0.7, p, side)
        b = tyre_forces(kappa, np.tan(alpha), fz, 0.7, p, side, alpha_is_tangent=True)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)


def test_unchecked_path_equals_checked_path():
    p = load_vehicle().tyre
    rng = np.random.default_rng(0)
    kappa, alpha = rng.uniform(-1, 1, (50, 4)), rng.uniform(-0.5, 0.5, (50, 4))
    fz, mu = rng.uniform(0, 9000, (50, 4)), rng.uniform(0.2, 1.1, (50, 1))
    side = np.array([-1.0, 1.0, -1.0, 1.0])
    a = tyre_forces(kappa, alpha, fz, mu, p, side)
    b = tyre_forces(kappa, alpha, fz, mu, p, side, check_inputs=False)
    np.testing.assert_array_equal(a, b)
