"""ISO 3888-1 double lane change: the course's geometry and a path through its gates.

Course (vehicle width ``w``): section 1, 15 m, lane width 1.1 w + 0.25 m; section 2, 30 m,
free; section 3, 25 m, lane width 1.2 w + 0.25 m; section 4, 25 m, free; section 5, 15 m (the
standard's length; some implementations use 30 m), lane width 1.3 w + 0.25 m. The 3.5 m offset
is measured between the outer cone lines of sections 1 and 3 (the cone line on the side away
from the change), and sections 1 and 5 share that outer cone line. Cones stand on both edges of
sections 1, 3 and 5 every :data:`CONE_SPACING_M` metres, ends included.

The path (:func:`plan_dlc_path`) is the one a skilled test driver aims for: the CoG's lateral
offset ``y(x)`` with the lowest peak curvature (hence the lowest peak lateral acceleration at a
given speed) such that the car's plan-view rectangle, at the path's heading, keeps a margin
from every cone, with a bounded curvature rate (the driver cannot turn the wheel infinitely
fast). It is a linear programme (HiGHS through :func:`scipy.optimize.linprog`): the cone
constraints are linear in ``y`` once the heading is small (``sin psi ~ psi ~ y'``, below 0.2 rad
on this course, so the neglected terms are under 2 % of a half car length).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

CONE_SPACING_M = 5.0
ISO3888_SECTIONS_M = (15.0, 30.0, 25.0, 25.0, 15.0)
ISO3888_OFFSET_M = 3.5
#: Planning grid step along the course (m).
PATH_STEP_M = 0.25
#: Straight road planned before section 1 and after section 5 (m): the path starts and ends
#: on the original line with zero heading and curvature.
PATH_LEAD_M = 15.0
PATH_TAIL_M = 30.0


@dataclass(frozen=True)
class Iso3888Course:
    """Geometry of one ISO 3888-1 double lane change for a vehicle width (m)."""

    vehicle_width_m: float

    @property
    def lane_widths_m(self) -> tuple[float, float, float]:
        w = self.vehicle_width_m
        return (1.1 * w + 0.25, 1.2 * w + 0.25, 1.3 * w + 0.25)

    def lane_centres_m(self) -> tuple[float, float, float]:
        """Lateral centre of sections 1, 3 and 5 for a change to the left (+y)."""
        w1, w3, w5 = self.lane_widths_m
        outer = -w1 / 2
        return 0.0, outer + ISO3888_OFFSET_M + w3 / 2, outer + w5 / 2

    def gated_sections(self, x_start: float, sign: float) -> list[tuple[float, float, float,
                                                                          float]]:
        """(x_from, x_to, y_centre, width) of sections 1, 3, 5."""
        s = np.cumsum((0.0,) + ISO3888_SECTIONS_M) + x_start
        c1, c3, c5 = self.lane_centres_m()
        w1, w3, w5 = self.lane_widths_m
        return [(s[0], s[1], sign * c1, w1), (s[2], s[3], sign * c3, w3),
                (s[4], s[5], sign * c5, w5)]

    def cones(self, x_start: float, sign: float) -> np.ndarray:
        """Cone positions (m), shape (k, 2)."""
        pts = []
        for x0, x1, yc, width in self.gated_sections(x_start, sign):
            n = int(round((x1 - x0) / CONE_SPACING_M)) + 1
            xs = np.linspace(x0, x1, n)
            for edge in (-1.0, 1.0):
                pts.extend((x, yc + edge * width / 2) for x in xs)
        return np.array(pts)


@dataclass(frozen=True, kw_only=True)
class CarOutline:
    """The car's plan-view rectangle relative to its CoG (m)."""

    length_m: float
    width_m: float
    #: Longitudinal position of the rectangle's centre ahead of the CoG (m; negative behind).
    centre_ahead_of_cog_m: float


def course_length_m() -> float:
    """Length of one DLC from the start of section 1 to the end of section 5 (m)."""
    return float(sum(ISO3888_SECTIONS_M))


def plan_dlc_path(
    car: CarOutline,
    margin_m: float = 0.06,
    max_curvature_rate_per_m2: float = 0.004,
    max_heading_in_lane_rad: float | None = 0.02,
    boundary_step_m: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Lowest-peak-curvature CoG path through one left ISO 3888-1 DLC starting at x = 0.

    The lane edges of sections 1, 3 and 5 are treated as walls (checked every
    ``boundary_step_m``; ``CONE_SPACING_M`` checks the cones only) and the car's heading is kept
    within ``max_heading_in_lane_rad`` of the lane's while its CoG is in a gated section.

    Why the heading bound: without it the lowest-curvature path is one long swing of about
    110 m wavelength that cuts diagonally through the gated lanes' slack (peak curvature
    0.0056 1/m, 2.1 m/s^2 at 70 km/h): it passes the gates but is no lane change as a test
    driver drives it. With 0.02 rad the peak curvature is 0.0155 1/m (5.8 m/s^2 at 70 km/h,
    7.6 at 80), the level measured in real ISO 3888-1 runs; with 0 the course is infeasible
    at the default curvature rate.

    Parameters
    ----------
    car : CarOutline
        Plan-view rectangle of the car (its width also sets the lane widths).
    margin_m : float
        Clearance kept between the rectangle and the lane edges (m, >= 0), for tracking error.
    max_curvature_rate_per_m2 : float
        Bound on ``|d(curvature)/dx|`` (1/m^2, > 0): the driver's finite steering rate.
    max_heading_in_lane_rad : float or None
        Heading bound inside the gated sections (rad, >= 0); None for no bound.
    boundary_step_m : float
        Spacing (m, > 0) of the points where the lane edges are enforced.

    Returns
    -------
    x, y : ndarray
        Course positions (m, from ``-PATH_LEAD_M`` to the end of section 5 plus
        ``PATH_TAIL_M``) and the CoG's lateral offset there (m, + left). A right change is
        ``-y``.

    Raises
    ------
    ValueError
        If no path keeps the margin (the car is too wide for its lanes, or the margin too big).
    """
    if not margin_m >= 0:
        raise ValueError(f"margin_m: expected >= 0 [m], got {margin_m}")
    if not max_curvature_rate_per_m2 > 0:
        raise ValueError(f"max_curvature_rate_per_m2: expected > 0 [1/m^2], got "
                         f"{max_curvature_rate_per_m2}")
    if max_heading_in_lane_rad is not None and not max_heading_in_lane_rad >= 0:
        raise ValueError(f"max_heading_in_lane_rad: expected >= 0 [rad] or None, got "
                         f"{max_heading_in_lane_rad}")
    if not boundary_step_m > 0:
        raise ValueError(f"boundary_step_m: expected > 0 [m], got {boundary_step_m}")
    x, y = _plan(car, float(margin_m), float(max_curvature_rate_per_m2),
                 None if max_heading_in_lane_rad is None else float(max_heading_in_lane_rad),
                 float(boundary_step_m))
    return x.copy(), y.copy()


@lru_cache(maxsize=32)
def _plan(car: CarOutline, margin: float, rate: float, max_heading: float | None,
          boundary_step_m: float) -> tuple[np.ndarray, np.ndarray]:
    h = PATH_STEP_M
    end = course_length_m() + PATH_TAIL_M
    x = np.arange(-PATH_LEAD_M, end + h / 2, h)
    n = x.size
    # Unknowns: y_0..y_(n-1), then the peak |y''| bound t. Objective: t (lowest peak
    # curvature; y'' is the curvature to within (1 + y'^2)^1.5 < 1.06 here).
    i = np.arange(1, n - 1)
    d2 = sparse.csr_matrix(
        (np.concatenate([np.ones(i.size), -2 * np.ones(i.size), np.ones(i.size)]) / h**2,
         (np.tile(np.arange(i.size), 3), np.concatenate([i - 1, i, i + 1]))),
        shape=(i.size, n),
    )
    j = np.arange(i.size - 1)
    d3 = sparse.csr_matrix(
        (np.concatenate([-np.ones(j.size), np.ones(j.size)]) / h,
         (np.tile(j, 2), np.concatenate([j, j + 1]))), shape=(j.size, i.size)) @ d2
    # Constraints on y alone (G y <= g): the curvature rate, then the lane edges, then the
    # heading in the lanes.
    rows, rhs = [d3, -d3], [np.full(j.size, rate), np.full(j.size, rate)]
    # Cone constraints. With the CoG at (x_k, y_k) and heading psi_k = y'(x_k), a cone at
    # (xc, yc) sits at body coordinates lx = xc - x_k, ly = yc - y_k - psi_k (xc - x_k) to first
    # order. While lx is within the rectangle's length (plus the margin), |ly| must exceed half
    # the width plus the margin, on the side of the lane the cone marks. Edge points every
    # boundary_step_m stand for the cones (5 m) or for a continuous edge (small steps).
    course = Iso3888Course(car.width_m)
    half_w = car.width_m / 2 + margin
    lo = car.centre_ahead_of_cog_m - car.length_m / 2 - margin
    hi = car.centre_ahead_of_cog_m + car.length_m / 2 + margin
    c_rows, c_cols, c_vals, c_rhs = [], [], [], []
    gates = course.gated_sections(0.0, 1.0)
    r = 0
    for x0, x1, yc_lane, width in gates:
        nc = int(round((x1 - x0) / boundary_step_m)) + 1
        for xc in np.linspace(x0, x1, nc):
            for edge in (-1.0, 1.0):
                yc = yc_lane + edge * width / 2
                ks = np.flatnonzero((xc - x >= lo) & (xc - x <= hi))
                ks = ks[(ks > 0) & (ks < n - 1)]
                for k in ks:
                    dxk = xc - x[k]
                    # ly = yc - y_k - dxk (y_(k+1) - y_(k-1)) / (2h)
                    # left-edge cone (edge = +1): ly >= half_w  <=>  y_k + dxk psi_k <= yc - hw
                    # right-edge cone (edge = -1): ly <= -half_w <=> -(y_k + dxk psi_k) <= -yc - hw
                    s = edge
                    c_rows += [r, r, r]
                    c_cols += [k, k + 1, k - 1]
                    c_vals += [s, s * dxk / (2 * h), -s * dxk / (2 * h)]
                    c_rhs.append(s * yc - half_w)
                    r += 1
    if max_heading is not None:
        # |y'| <= max_heading while the CoG is in a gated section (central difference).
        for x0, x1, _, _ in gates:
            for k in np.flatnonzero((x >= x0) & (x <= x1)):
                for s in (1.0, -1.0):
                    c_rows += [r, r]
                    c_cols += [k + 1, k - 1]
                    c_vals += [s / (2 * h), -s / (2 * h)]
                    c_rhs.append(max_heading)
                    r += 1
    rows.append(sparse.csr_matrix((c_vals, (c_rows, c_cols)), shape=(r, n)))
    rhs.append(np.array(c_rhs))
    g_mat = sparse.vstack(rows).tocsr()
    g_rhs = np.concatenate(rhs)
    # Straight, on the original line, at both ends: y = y' = y'' = 0 over the first and last
    # three samples.
    eq = sparse.csr_matrix((np.ones(6), (np.arange(6), [0, 1, 2, n - 3, n - 2, n - 1])),
                           shape=(6, n))
    m = i.size
    # Stage 1, unknowns (y, t): minimise t with |y''| <= t.
    one = sparse.csr_matrix(np.ones((m, 1)))
    a_ub = sparse.vstack([sparse.hstack([g_mat, sparse.csr_matrix((g_mat.shape[0], 1))]),
                          sparse.hstack([d2, -one]), sparse.hstack([-d2, -one])]).tocsr()
    b_ub = np.concatenate([g_rhs, np.zeros(2 * m)])
    cost = np.zeros(n + 1)
    cost[-1] = 1.0
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=sparse.hstack([eq, sparse.csr_matrix((6, 1))]),
                  b_eq=np.zeros(6), bounds=[(None, None)] * n + [(0, None)], method="highs")
    _check(res, margin, car)
    peak = res.x[-1]
    # Stage 2, unknowns (y, u): with the peak held (0.1 % slack), minimise sum |y''| (u_i >=
    # |y''_i|). The min-max optimum is not unique; this picks the one that steers only where
    # it must (no idle S-bends before or after the course).
    eye = sparse.identity(m, format="csr")
    a_ub = sparse.vstack([sparse.hstack([g_mat, sparse.csr_matrix((g_mat.shape[0], m))]),
                          sparse.hstack([d2, -eye]), sparse.hstack([-d2, -eye])]).tocsr()
    cost = np.concatenate([np.zeros(n), np.ones(m)])
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=sparse.hstack([eq, sparse.csr_matrix((6, m))]),
                  b_eq=np.zeros(6), bounds=[(None, None)] * n + [(0, peak * 1.001)] * m,
                  method="highs")
    _check(res, margin, car)
    y = res.x[:n]
    y.setflags(write=False)
    x.setflags(write=False)
    return x, y


def _check(res, margin: float, car: CarOutline) -> None:
    if res.status != 0:
        raise ValueError(f"no path through the ISO 3888-1 gates keeps margin_m = {margin} m "
                         f"for a car {car.width_m} m wide and {car.length_m} m long "
                         f"({res.message})")
