"""The ISO 3888-1 double lane change: planned path, preview driver, gates passed, lateral
acceleration reached (issue 10 item 1)."""

from __future__ import annotations

import numpy as np
import pytest

from vehicle.config import ConfigError
from vehicle.course import CarOutline, Iso3888Course, plan_dlc_path
from vehicle.driver import PreviewGains, preview_gains
from vehicle.grids import dlc_scenario
from vehicle.manoeuvres import DLC_APPROACH_M
from vehicle.params import load_vehicle
from vehicle.simulate import simulate_batch

VP = load_vehicle()
SPEEDS_KMH = (30.0, 50.0, 70.0, 80.0)
CAR = CarOutline(length_m=VP.length_m, width_m=VP.width_m,
                 centre_ahead_of_cog_m=(VP.cog_to_front_axle_m - VP.cog_to_rear_axle_m) / 2)


@pytest.fixture(scope="module")
def one_dlc_per_speed():
    """One left DLC at each of 30, 50, 70, 80 km/h on mu = 1 (the first half of a reference
    record), integrated as one batch."""
    return simulate_batch([dlc_scenario(v, 1.0, direction="left") for v in SPEEDS_KMH], VP)


def _rectangle_clearance(x, y, yaw, course: Iso3888Course):
    """Smallest distance (m) from the car's exact rectangle to the lane edges of the gated
    sections, over every instant whose rectangle overlaps a gated section; < 0 = outside."""
    co = CAR.centre_ahead_of_cog_m
    s = np.linspace(co - CAR.length_m / 2, co + CAR.length_m / 2, 21)
    worst = np.inf
    for side in (-1.0, 1.0):
        px = x[:, None] + s * np.cos(yaw)[:, None] - side * CAR.width_m / 2 * np.sin(yaw)[:, None]
        py = y[:, None] + s * np.sin(yaw)[:, None] + side * CAR.width_m / 2 * np.cos(yaw)[:, None]
        for x0, x1, yc, width in course.gated_sections(0.0, 1.0):
            inside = (px >= x0) & (px <= x1)
            if inside.any():
                clear = width / 2 - np.abs(py - yc)
                worst = min(worst, clear[inside].min())
    return worst


def test_planned_path_keeps_the_car_in_every_lane_with_its_margin():
    x, y = plan_dlc_path(CAR, margin_m=0.06)
    yaw = np.arctan(np.gradient(y, x))
    # Checked with the exact rotated rectangle (the planner linearises the heading).
    assert _rectangle_clearance(x, y, yaw, Iso3888Course(VP.width_m)) > 0.05
    # It makes the change: the CoG is in lane 3's centre band and back in lane 5.
    c1, c3, c5 = Iso3888Course(VP.width_m).lane_centres_m()
    mid3 = np.argmin(np.abs(x - 57.5))
    assert abs(y[mid3] - c3) < 0.3
    assert y[0] == pytest.approx(0.0, abs=1e-9) and y[-1] == pytest.approx(0.0, abs=1e-9)


def test_heading_bound_in_the_lanes_is_what_sets_the_curvature():
    """Lined up with the lanes, the path needs ~6 m/s^2 at 70 km/h; free to cut diagonally
    through the lanes' slack, far less (the long-swing path the planner's docstring names)."""
    v = 70 / 3.6
    peaks = {}
    for bound in (0.02, None):
        x, y = plan_dlc_path(CAR, max_heading_in_lane_rad=bound)
        k = np.gradient(np.gradient(y, x), x)
        peaks[bound] = np.abs(k).max() * v * v
        if bound is not None:
            psi = np.gradient(y, x)
            in_lanes = np.zeros_like(x, dtype=bool)
            for x0, x1, _, _ in Iso3888Course(VP.width_m).gated_sections(0.0, 1.0):
                in_lanes |= (x >= x0) & (x <= x1)
            assert np.abs(psi[in_lanes]).max() <= bound * 1.01
    assert 5.5 < peaks[0.02] < 7.0
    assert peaks[None] < 0.5 * peaks[0.02]


def test_planner_rejects_bad_arguments_and_infeasible_margins():
    with pytest.raises(ValueError, match="margin_m"):
        plan_dlc_path(CAR, margin_m=-0.1)
    with pytest.raises(ValueError, match="max_curvature_rate_per_m2"):
        plan_dlc_path(CAR, max_curvature_rate_per_m2=0.0)
    with pytest.raises(ValueError, match="no path"):
        plan_dlc_path(CAR, margin_m=0.3)  # wider than lane 1's slack (0.215 m a side)


def test_gains_are_validated_and_the_design_is_stable():
    with pytest.raises(ConfigError, match="steer_scale_rad"):
        PreviewGains(steer_scale_rad=-1.0)
    with pytest.raises(ValueError, match="speed_m_s"):
        preview_gains(VP, 0.0, PreviewGains())
    # A pure lateral offset is steered away from (e > 0, car left of the path: steer right).
    k, kw = preview_gains(VP, 20.0, PreviewGains())
    assert k[2] > 0
    # Curvature ahead is steered into (a left bend, kappa > 0, needs positive steering:
    # u = -sum kw kappa > 0), and the preview weights fade with distance.
    assert kw.sum() < 0 and abs(kw[-1]) < 0.05 * np.abs(kw).max()


@pytest.mark.parametrize("i", range(len(SPEEDS_KMH)), ids=[f"{v:g}kmh" for v in SPEEDS_KMH])
def test_every_gate_passed_on_dry_road(one_dlc_per_speed, i):
    res = one_dlc_per_speed
    assert res.metadata["cone_hits"][i] == 0
    d = res.diagnostics
    # The change was made: in the middle of section 3 the CoG is in lane 3.
    c3 = Iso3888Course(VP.width_m).lane_centres_m()[1]
    x = d["x_m"][i] - DLC_APPROACH_M
    j = np.argmin(np.abs(x - 57.5))
    assert abs(d["y_m"][i][j] - c3) < (Iso3888Course(VP.width_m).lane_widths_m[1]
                                       - VP.width_m) / 2


@pytest.mark.parametrize("i", range(len(SPEEDS_KMH)), ids=[f"{v:g}kmh" for v in SPEEDS_KMH])
def test_the_driven_car_stays_in_every_lane_with_its_exact_rectangle(one_dlc_per_speed, i):
    """Issue 23: the gates were judged only by the simulator's own point-cone ``cone_hits``;
    the exact rotated rectangle of the car was applied to the planned path alone. Here it is
    applied to the path the driver actually drove (every 1 ms state of the plant): the
    smallest clearance to the lane edges of the gated sections stays positive. Measured
    (2026-12-20): 0.040 / 0.048 / 0.032 / 0.016 m at 30 / 50 / 70 / 80 km/h; the same paths
    moved 0.3 m sideways give -0.25 to -0.27 m."""
    d = one_dlc_per_speed.diagnostics
    clearance = _rectangle_clearance(d["x_m"][i] - DLC_APPROACH_M, d["y_m"][i],
                                     d["yaw_rad"][i], Iso3888Course(VP.width_m))
    assert 0.0 < clearance < 0.5  # inside, and the course is tight (not a trivially wide road)


def test_peak_lateral_acceleration_at_70_on_dry(one_dlc_per_speed):
    ay = np.abs(one_dlc_per_speed.diagnostics["ay_m_s2"])
    assert ay[SPEEDS_KMH.index(70.0)].max() >= 5.5
    # Physics: below the friction limit (|ay| <= mu g with the tyre's peak ~1), and rising
    # with speed along the same path.
    peaks = ay.max(axis=1)
    assert peaks.max() < 9.81
    assert np.all(np.diff(peaks) > 0)
