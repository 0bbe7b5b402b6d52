"""Manoeuvres: what the driver is asked to do in a run.

A :class:`Scenario` describes one run (manoeuvre, speed, friction, parameters, seed). Each
program family (open loop: J-turn, sine, launch and the profiles of :mod:`vehicle.profiles`;
closed loop: the DLC; the ISO 4138 circle) turns its scenarios into a *program* object that
gives the steering-wheel angle and target speed at each step and collects per-run metadata
such as cone hits; a batch of several families is driven by a :class:`MixedProgram`.

Every run starts with a run-in of :data:`RUN_IN_S` seconds of straight driving at the target
speed, so the manoeuvre itself starts in steady state.

ISO 3888-1 double lane change, as implemented here (vehicle width ``w``): section 1, 15 m,
lane width 1.1 w + 0.25 m; section 2, 30 m, free; section 3, 25 m, lane width 1.2 w + 0.25 m;
section 4, 25 m, free; section 5, 15 m (the standard's length; some implementations use
30 m), lane width 1.3 w + 0.25 m. The 3.5 m offset is measured between the outer cone lines
of sections 1 and 3 (the cone line on the side away from the change), and sections 1 and 5
share that outer cone line. Cones stand on both edges of sections 1, 3 and 5 at every
:data:`CONE_SPACING_M` metres, ends included. A cone is hit when it lies inside the car's
plan-view rectangle at any instant checked (every 10 ms).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vehicle import profiles
from vehicle.batch_params import per_run, per_run_vehicles
from vehicle.config import ConfigError
from vehicle.course import (  # noqa: F401  (CONE_SPACING_M, ISO3888_OFFSET_M re-exported)
    CONE_SPACING_M,
    ISO3888_OFFSET_M,
    ISO3888_SECTIONS_M,
    PATH_STEP_M,
    CarOutline,
    Iso3888Course,
    plan_dlc_path,
)
from vehicle.driver import CircleFollower, PreviewPathFollower
from vehicle.params import VehicleParams
from vehicle.profiles import REVERSE_MAX_KMH, RUN_IN_S
from vehicle.road import FLAT_ROAD, Road, road_from_mapping

#: Manoeuvre kinds. ``jturn`` (ISO 7401 step steer when ramped at 200-500 deg/s), ``sine``,
#: ``dlc``, ``launch`` and the standard manoeuvres of :mod:`vehicle.profiles`.
KINDS = ("jturn", "sine", "dlc", "launch", "sine_dwell", "slalom", "random_steer",
         "stop_and_go", "brake_in_turn", "everyday", "circle", "reverse")
#: ISO 4138 constant-radius run (``circle``): start speed (m/s) and settling time (s) before
#: the speed is raised at ``speed_ramp_m_s2`` to ``speed_kmh``.
CIRCLE_START_M_S = 20.0 / 3.6
CIRCLE_SETTLE_S = 3.0
#: Scenario fields every dataset's runs table carries; fields added later appear in a run's
#: row only when they differ from their default, so the rows (and dataset hashes) of records
#: that do not use them stay what they were.
ROW_FIELDS = ("manoeuvre", "speed_kmh", "mu", "direction", "steering_wheel_angle_deg",
              "steering_rate_deg_s", "frequency_hz", "duration_s", "seed")
DIRECTIONS = ("left", "right", "left_right")

# Lane-change record layout (m): approach, first DLC, straight between, second DLC, run-out.
DLC_APPROACH_M = 60.0
DLC_GAP_M = 110.0
DLC_RUNOUT_M = 30.0


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One run.

    Parameters
    ----------
    manoeuvre : str
        ``jturn``, ``sine``, ``dlc`` or ``launch`` (start from rest and accelerate to the
        target speed with full throttle, straight), or one of :mod:`vehicle.profiles`
        (``reverse``: parking-speed reversing in reverse gear).
    speed_kmh : float
        Target speed, km/h (0 < speed <= 200); for ``reverse`` the reversing speed (a
        magnitude, at most :data:`vehicle.profiles.REVERSE_MAX_KMH`).
    mu : float
        Road friction coefficient (0 < mu <= 1.5).
    direction : str
        ``left``/``right`` (J-turn, sine: sign of the first steer); ``left_right`` for the
        reference's left DLC followed by a right DLC (``left`` or ``right`` for one DLC).
    steering_wheel_angle_deg : float
        J-turn hold angle / sine amplitude, deg at the steering wheel.
    steering_rate_deg_s : float
        J-turn ramp rate, deg/s at the steering wheel.
    frequency_hz : float
        Sine-steer frequency (one full period is steered).
    duration_s : float, optional
        Record length including the run-in; default depends on the manoeuvre (12 s for a
        J-turn, run-in + 1.5 periods + 4 s for a sine, the course length over the speed for
        a DLC, 20 s for a launch; the profiles' own lengths for the others).
    seed : int
        Seed of every random draw for this run (sensor noise and offsets, random steering).
    deceleration_m_s2 : float
        ``brake_in_turn``: the deceleration the driver brakes at (m/s^2, 0 < d <= 10).
    radius_m : float
        ``circle``: radius of the circle held (m, 5 < R <= 1000).
    speed_ramp_m_s2 : float
        ``circle``: rate the speed is raised at (m/s^2, 0 < a <= 2).
    road : Road
        Bank, grade and friction changes (:mod:`vehicle.road`); default flat and uniform.
    """

    manoeuvre: str
    speed_kmh: float
    mu: float
    direction: str = "left"
    steering_wheel_angle_deg: float = 0.0
    steering_rate_deg_s: float = 400.0
    frequency_hz: float = 0.5
    duration_s: float | None = None
    seed: int = 0
    deceleration_m_s2: float = 3.0
    radius_m: float = 40.0
    speed_ramp_m_s2: float = 0.2
    road: Road = FLAT_ROAD  # vehicle/road.py; a table (e.g. from a study file) is converted

    def __post_init__(self) -> None:
        object.__setattr__(self, "road", road_from_mapping(self.road))
        if self.manoeuvre not in KINDS:
            raise ConfigError(f"manoeuvre: expected one of {KINDS}, got {self.manoeuvre!r}")
        if self.direction not in DIRECTIONS:
            raise ConfigError(f"direction: expected one of {DIRECTIONS}, got {self.direction!r}")
        if self.manoeuvre != "dlc" and self.direction == "left_right":
            raise ConfigError("direction: 'left_right' only applies to manoeuvre 'dlc'")
        if not (0.0 < self.speed_kmh <= 200.0):
            raise ConfigError(f"speed_kmh: expected 0 < speed <= 200 [km/h], got {self.speed_kmh}")
        if self.manoeuvre == "reverse":
            if self.speed_kmh > REVERSE_MAX_KMH:
                raise ConfigError(f"speed_kmh: expected 0 < speed <= {REVERSE_MAX_KMH:g} [km/h] "
                                  f"for 'reverse' (parking speed), got {self.speed_kmh}")
        if not (0.0 < self.mu <= 1.5):
            raise ConfigError(f"mu: expected 0 < mu <= 1.5 [1], got {self.mu}")
        for name in ("steering_wheel_angle_deg",):
            v = getattr(self, name)
            if not (0.0 <= v <= 720.0):
                raise ConfigError(f"{name}: expected 0..720 [deg], got {v}")
        if not (self.steering_rate_deg_s > 0):
            raise ConfigError(f"steering_rate_deg_s: expected > 0 [deg/s], got "
                              f"{self.steering_rate_deg_s}")
        if not (0.0 < self.frequency_hz <= 5.0):
            raise ConfigError(f"frequency_hz: expected 0 < f <= 5 [Hz], got {self.frequency_hz}")
        if self.duration_s is not None and not (RUN_IN_S < self.duration_s <= 600.0):
            raise ConfigError(f"duration_s: expected {RUN_IN_S} < d <= 600 [s], got "
                              f"{self.duration_s}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed: expected a non-negative integer, got {self.seed!r}")
        if not (5.0 < self.radius_m <= 1000.0):
            raise ConfigError(f"radius_m: expected 5 < R <= 1000 [m], got {self.radius_m}")
        if not (0.0 < self.speed_ramp_m_s2 <= 2.0):
            raise ConfigError(f"speed_ramp_m_s2: expected 0 < a <= 2 [m/s^2], got "
                              f"{self.speed_ramp_m_s2}")
        if not (0.0 < self.deceleration_m_s2 <= 10.0):
            raise ConfigError(f"deceleration_m_s2: expected 0 < d <= 10 [m/s^2], got "
                              f"{self.deceleration_m_s2}")

    @property
    def speed_m_s(self) -> float:
        return self.speed_kmh / 3.6

    @property
    def record_duration_s(self) -> float:
        """Record length (s), run-in included."""
        if self.duration_s is not None:
            return self.duration_s
        if self.manoeuvre == "jturn":
            return 12.0
        if self.manoeuvre == "sine":
            return RUN_IN_S + 1.5 / self.frequency_hz + 4.0
        if self.manoeuvre == "launch":
            return 20.0
        if self.manoeuvre == "circle":
            ramp = max(self.speed_m_s - CIRCLE_START_M_S, 0.0) / self.speed_ramp_m_s2
            return round(RUN_IN_S + CIRCLE_SETTLE_S + ramp + 1.0, 3)
        if self.manoeuvre != "dlc":
            return _profile_duration_s(self)
        n_dlc = 2 if self.direction == "left_right" else 1
        length = DLC_APPROACH_M + n_dlc * sum(ISO3888_SECTIONS_M) + DLC_RUNOUT_M
        length += DLC_GAP_M * (n_dlc - 1)
        return round(length / self.speed_m_s, 3)

    def as_row(self) -> dict:
        """The run's row of a dataset's runs table (see :data:`ROW_FIELDS`)."""
        row = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ROW_FIELDS or value != f.default:
                row[f.name] = value
        row["duration_s"] = self.record_duration_s
        row.pop("road", None)
        row.update(self.road.as_row())  # road_* columns, none for the default road
        return row


def _profile_duration_s(s: Scenario) -> float:
    """Default record length (s, run-in included) of the :mod:`vehicle.profiles` manoeuvres."""
    v = s.speed_m_s
    if s.manoeuvre == "sine_dwell":
        return round(RUN_IN_S + profiles.sine_dwell_period_s() + 3.0, 3)
    if s.manoeuvre == "slalom":
        return round(RUN_IN_S + 4.0 / s.frequency_hz + 2.0, 3)
    if s.manoeuvre == "random_steer":
        return 30.0
    if s.manoeuvre == "stop_and_go":
        return round(RUN_IN_S + 2 * profiles.stop_and_go_cycle_s(v) + profiles.STAND_S, 3)
    if s.manoeuvre == "brake_in_turn":
        ramp = s.steering_wheel_angle_deg / s.steering_rate_deg_s
        return round(RUN_IN_S + ramp + profiles.TURN_SETTLE_S + v / s.deceleration_m_s2 + 2.0,
                     3)
    if s.manoeuvre == "everyday":
        return 180.0
    if s.manoeuvre == "reverse":
        rest = profiles.reverse_phases_s(v, math.radians(s.steering_wheel_angle_deg),
                                         math.radians(s.steering_rate_deg_s))[-1]
        return round(RUN_IN_S + float(rest) + profiles.STAND_S, 3)
    raise ValueError(f"manoeuvre: no default duration for {s.manoeuvre!r}")


def _sign(direction: str) -> float:
    return 1.0 if direction.startswith("left") else -1.0


class OpenLoopProgram:
    """Open-loop manoeuvres: steering and target speed as functions of time.

    J-turn, sine steer and launch (constant target speed), and the standard manoeuvres of
    :mod:`vehicle.profiles`. Runs of these kinds may be mixed in one batch.
    """

    def __init__(self, scenarios: list[Scenario],
                 vehicle: VehicleParams | Sequence[VehicleParams] | None = None) -> None:
        kind = np.array([s.manoeuvre for s in scenarios])
        self.jturn = (kind == "jturn") | (kind == "brake_in_turn")
        self.sine = kind == "sine"
        self.launch = kind == "launch"
        self.sine_dwell = kind == "sine_dwell"
        self.slalom = kind == "slalom"
        self.brake_in_turn = kind == "brake_in_turn"
        self.stop_and_go = kind == "stop_and_go"
        self.reverse = kind == "reverse"
        self.release = np.array([profiles.throttle_release_s(s.manoeuvre) for s in scenarios])
        # Precomputed seeded profiles on a PROFILE_STEP_S grid: (steer rad, target m/s).
        self.tabled = (kind == "random_steer") | (kind == "everyday")
        self.table_steer: np.ndarray | None = None
        self.table_target: np.ndarray | None = None
        if self.tabled.any():
            n_tab = int(np.ceil(max(s.record_duration_s for s in scenarios)
                                / profiles.PROFILE_STEP_S)) + 2
            self.table_steer = np.zeros((len(scenarios), n_tab))
            self.table_target = np.zeros((len(scenarios), n_tab))
            for i, s in enumerate(scenarios):
                amp = math.radians(s.steering_wheel_angle_deg)
                if s.manoeuvre == "random_steer":
                    w = profiles.random_steer_profile(s.seed, s.record_duration_s, amp,
                                                      s.frequency_hz)
                    self.table_steer[i, : w.size] = w[:n_tab]
                    self.table_target[i] = s.speed_m_s
                elif s.manoeuvre == "everyday":
                    w, v = profiles.everyday_profiles(s.seed, s.record_duration_s,
                                                      s.speed_m_s, amp)
                    self.table_steer[i, : w.size] = w[:n_tab]
                    self.table_target[i, : v.size] = v[:n_tab]
        self.decel = np.array([s.deceleration_m_s2 for s in scenarios])
        self.sign = np.array([_sign(s.direction) for s in scenarios])
        self.amp = np.radians([s.steering_wheel_angle_deg for s in scenarios])
        self.rate = np.radians([s.steering_rate_deg_s for s in scenarios])
        self.freq = np.array([s.frequency_hz for s in scenarios])
        self.target = np.array([s.speed_m_s for s in scenarios])
        self.n = len(scenarios)

    def initial_speed(self) -> np.ndarray:
        from_rest = self.launch | self.stop_and_go | self.reverse
        if self.table_target is not None:
            from_rest = from_rest | (self.tabled & (self.table_target[:, 0] <= 0))
        return np.where(from_rest, 0.0, self.target)

    def full_throttle(self) -> np.ndarray:
        """Runs whose driver floors the throttle until the target speed (launch)."""
        return self.launch

    def reverse_gear(self) -> np.ndarray:
        """Runs driven in reverse gear throughout (``reverse``)."""
        return self.reverse

    def throttle_release_s(self) -> np.ndarray:
        """Per run, the time (s) from which the throttle stays closed (inf: never)."""
        return self.release

    def controls(self, t: float, state, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(steering-wheel angle in rad, target speed in m/s) at time ``t`` (s); ``dt`` (s)
        is the step the command will be held for."""
        tm = max(t - RUN_IN_S, 0.0)
        sw = np.where(self.jturn, np.minimum(self.rate * tm, self.amp), 0.0)
        if self.sine.any():
            phase = np.minimum(tm * self.freq, 1.0)
            sw = np.where(self.sine, self.amp * np.sin(2 * np.pi * phase), sw)
        target = self.target
        if self.sine_dwell.any() or self.slalom.any() or self.stop_and_go.any() or \
                self.brake_in_turn.any() or self.tabled.any() or self.reverse.any():
            sw, target = self._standard(t, tm, sw)
        return self.sign * sw, target

    def _standard(self, t: float, tm: float, sw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Steering and target speed of the :mod:`vehicle.profiles` manoeuvres."""
        target = self.target
        if self.sine_dwell.any():
            sw = np.where(self.sine_dwell, profiles.sine_dwell_steer(tm, self.amp), sw)
        if self.slalom.any():
            sw = np.where(self.slalom, self.amp * np.sin(2 * np.pi * self.freq * tm), sw)
        if self.stop_and_go.any():
            # From rest: the run-in is spent standing.
            target = np.where(self.stop_and_go,
                              profiles.stop_and_go_target(np.full(self.n, t), self.target),
                              target)
        if self.brake_in_turn.any():
            t_brake = self.amp / self.rate + profiles.TURN_SETTLE_S
            slowed = np.maximum(self.target - self.decel * np.maximum(tm - t_brake, 0.0), 0.0)
            target = np.where(self.brake_in_turn, slowed, target)
        if self.reverse.any():
            sw = np.where(self.reverse,
                          profiles.reverse_steer(tm, self.amp, self.rate, self.target), sw)
            target = np.where(self.reverse,
                              profiles.reverse_target(tm, self.amp, self.rate, self.target),
                              target)
        if self.tabled.any():
            assert self.table_steer is not None and self.table_target is not None
            k = min(int(t / profiles.PROFILE_STEP_S), self.table_steer.shape[1] - 1)
            sw = np.where(self.tabled, self.table_steer[:, k], sw)
            target = np.where(self.tabled, self.table_target[:, k], target)
        return sw, target

    def check(self, t: float, state) -> None:  # nothing to check for open-loop runs
        return None

    def metadata(self) -> dict[str, np.ndarray]:
        return {"cone_hits": np.full(self.n, -1)}


class _DrivenForward:
    """Pedal defaults of the closed-loop programs: forward gear, the speed controller always
    in charge (no launch at full throttle, no throttle release)."""

    n: int

    def full_throttle(self) -> np.ndarray:
        return np.zeros(self.n, dtype=bool)

    def reverse_gear(self) -> np.ndarray:
        return np.zeros(self.n, dtype=bool)

    def throttle_release_s(self) -> np.ndarray:
        return np.full(self.n, np.inf)


class LaneChangeProgram(_DrivenForward):
    """ISO 3888-1 double lane change(s) with the preview driver at constant target speed.

    The reference path is :func:`vehicle.course.plan_dlc_path`'s: the lowest-peak-curvature
    path that keeps the car inside the lane boundaries (with a margin) and lined up with each
    gated lane, so the lane changes happen in the free sections as a test driver makes them.
    The :class:`vehicle.driver.PreviewPathFollower` follows it; on dry road the car passes every
    gate from 30 to 80 km/h. Cone hits are counted per run (``cone_hits`` in the metadata).
    """

    def __init__(self, scenarios: list[Scenario],
                 vehicle: VehicleParams | Sequence[VehicleParams]) -> None:
        self.n = len(scenarios)
        vehicles = per_run_vehicles(vehicle, self.n)
        self.target = np.array([s.speed_m_s for s in scenarios])
        # Each run's course (its lane widths follow the car's width), outline and planned path
        # are its own car's: a batch may hold several cars and their payload variants (the
        # CoG moves with a payload).
        outlines = [CarOutline(length_m=v.length_m, width_m=v.width_m,
                               centre_ahead_of_cog_m=(v.cog_to_front_axle_m
                                                      - v.cog_to_rear_axle_m) / 2)
                    for v in vehicles]
        self.half_len = per_run([c.length_m / 2 for c in outlines], column=True)
        self.half_w = per_run([c.width_m / 2 for c in outlines], column=True)
        self.centre_offset = per_run([c.centre_ahead_of_cog_m for c in outlines], column=True)
        paths: dict[CarOutline, tuple[np.ndarray, np.ndarray]] = {}
        courses: dict[float, Iso3888Course] = {}
        for c in outlines:
            if c not in paths:
                paths[c] = plan_dlc_path(c)
            if c.width_m not in courses:
                courses[c.width_m] = Iso3888Course(c.width_m)
        length = max(s.record_duration_s * s.speed_m_s for s in scenarios) + 50.0
        x = np.arange(-20.0, length, PATH_STEP_M)
        ys = np.zeros((self.n, x.size))
        cones = []
        for i, s in enumerate(scenarios):
            px, py = paths[outlines[i]]
            course = courses[outlines[i].width_m]
            signs = {"left": [1.0], "right": [-1.0], "left_right": [1.0, -1.0]}[s.direction]
            run_cones = []
            for k, sign in enumerate(signs):
                x0 = DLC_APPROACH_M + k * (sum(ISO3888_SECTIONS_M) + DLC_GAP_M)
                ys[i] += sign * np.interp(x, px + x0, py, left=0.0, right=0.0)
                run_cones.append(course.cones(x0, sign))
            cones.append(np.concatenate(run_cones))
        n_cones = max(len(c) for c in cones)
        self.cones = np.full((self.n, n_cones, 2), np.nan)
        for i, c in enumerate(cones):
            self.cones[i, : len(c)] = c
        self.hit = np.zeros((self.n, n_cones), dtype=bool)
        self.path_x, self.path_y = x, ys
        self.driver = PreviewPathFollower(self.n, x, ys, vehicles, self.target)
        self._last_check = -np.inf

    def initial_speed(self) -> np.ndarray:
        return self.target.copy()

    def controls(self, t: float, state, dt: float) -> tuple[np.ndarray, np.ndarray]:
        sw = self.driver(t, state.x_m, state.y_m, state.yaw_rad, state.vx_m_s, state.vy_m_s,
                         state.yaw_rate_rad_s, dt)
        return sw, self.target

    def check(self, t: float, state) -> None:
        """Mark cones inside the car's rectangle (every 10 ms)."""
        if t - self._last_check < 0.01 - 1e-9:
            return
        self._last_check = t
        dx = self.cones[:, :, 0] - state.x_m[:, None]
        dy = self.cones[:, :, 1] - state.y_m[:, None]
        c, s = np.cos(state.yaw_rad)[:, None], np.sin(state.yaw_rad)[:, None]
        lx = c * dx + s * dy - self.centre_offset
        ly = -s * dx + c * dy
        inside = (np.abs(lx) <= self.half_len) & (np.abs(ly) <= self.half_w)
        self.hit |= np.nan_to_num(inside, nan=0).astype(bool)

    def metadata(self) -> dict[str, np.ndarray]:
        return {"cone_hits": self.hit.sum(axis=1)}


class CircleProgram(_DrivenForward):
    """ISO 4138 steady-state circular driving at constant radius, speed raised slowly.

    The car starts at ``CIRCLE_START_M_S`` on the circle's tangent (the origin, heading +x),
    the :class:`vehicle.driver.CircleFollower` holds the radius, and after the run-in and
    :data:`CIRCLE_SETTLE_S` the target speed rises at ``speed_ramp_m_s2`` up to
    ``speed_kmh``. The understeer gradient is the slope of the road-wheel angle against ay
    (``delta = L / R + K ay`` at constant R).
    """

    def __init__(self, scenarios: list[Scenario],
                 vehicle: VehicleParams | Sequence[VehicleParams]) -> None:
        self.n = len(scenarios)
        vehicle = per_run_vehicles(vehicle, self.n)
        self.final = np.array([s.speed_m_s for s in scenarios])
        self.ramp = np.array([s.speed_ramp_m_s2 for s in scenarios])
        self.start = np.minimum(CIRCLE_START_M_S, self.final)
        self.driver = CircleFollower(
            self.n, np.array([s.radius_m for s in scenarios]),
            np.array([_sign(s.direction) for s in scenarios]), vehicle,
            float(self.final.max()) * 1.1)

    def initial_speed(self) -> np.ndarray:
        return self.start.copy()

    def controls(self, t: float, state, dt: float) -> tuple[np.ndarray, np.ndarray]:
        sw = self.driver(t, state.x_m, state.y_m, state.yaw_rad, state.vx_m_s, state.vy_m_s,
                         state.yaw_rate_rad_s, dt)
        tr = max(t - RUN_IN_S - CIRCLE_SETTLE_S, 0.0)
        return sw, np.minimum(self.start + self.ramp * tr, self.final)

    def check(self, t: float, state) -> None:  # nothing to check
        return None

    def metadata(self) -> dict[str, np.ndarray]:
        return {"cone_hits": np.full(self.n, -1)}


class _Rows:
    """The rows ``idx`` of a batch's plant state, read lazily (what a program looks at)."""

    __slots__ = ("_state", "_idx")

    def __init__(self, state, idx: np.ndarray) -> None:
        self._state, self._idx = state, idx

    def __getattr__(self, name: str) -> np.ndarray:
        return getattr(self._state, name)[self._idx]


class MixedProgram:
    """Runs of several program families in one batch: each family's program drives its rows.

    A batch's step costs about the same for 1 run as for 100 (:mod:`vehicle.batch_params`),
    so a campaign's manoeuvres share batches; every program computes row by row, so a run's
    commands are those it gets in a batch of its own family.
    """

    def __init__(self, scenarios: list[Scenario],
                 vehicle: VehicleParams | Sequence[VehicleParams]) -> None:
        self.n = len(scenarios)
        vehicles = per_run_vehicles(vehicle, self.n)
        rows: dict[str, list[int]] = {}
        for i, s in enumerate(scenarios):
            rows.setdefault(program_family(s), []).append(i)
        self.parts = [(np.array(idx), _PROGRAMS[family]([scenarios[i] for i in idx],
                                                        [vehicles[i] for i in idx]))
                      for family, idx in rows.items()]

    def _gather(self, values, dtype=float) -> np.ndarray:
        out = np.empty(self.n, dtype=dtype)
        for (idx, _), v in zip(self.parts, values, strict=True):
            out[idx] = v
        return out

    def initial_speed(self) -> np.ndarray:
        return self._gather(p.initial_speed() for _, p in self.parts)

    def full_throttle(self) -> np.ndarray:
        return self._gather((p.full_throttle() for _, p in self.parts), bool)

    def reverse_gear(self) -> np.ndarray:
        return self._gather((p.reverse_gear() for _, p in self.parts), bool)

    def throttle_release_s(self) -> np.ndarray:
        return self._gather(p.throttle_release_s() for _, p in self.parts)

    def controls(self, t: float, state, dt: float) -> tuple[np.ndarray, np.ndarray]:
        sw, target = np.empty(self.n), np.empty(self.n)
        for idx, program in self.parts:
            sw[idx], target[idx] = program.controls(t, _Rows(state, idx), dt)
        return sw, target

    def check(self, t: float, state) -> None:
        for idx, program in self.parts:
            program.check(t, _Rows(state, idx))

    def metadata(self) -> dict[str, np.ndarray]:
        metas = [p.metadata() for _, p in self.parts]
        return {k: self._gather((m[k] for m in metas), np.asarray(metas[0][k]).dtype)
                for k in metas[0]}


def make_program(scenarios: list[Scenario],
                 vehicle: VehicleParams | Sequence[VehicleParams]):
    """Program object for a batch of runs: that of their family, or a :class:`MixedProgram`.

    Parameters
    ----------
    scenarios : list of Scenario
    vehicle : VehicleParams or sequence of VehicleParams
        The (truth) vehicle of every run, or one per run (the closed-loop drivers design their
        gains for the car they drive).
    """
    families = {program_family(s) for s in scenarios}
    if len(families) > 1:
        return MixedProgram(scenarios, vehicle)
    return _PROGRAMS[families.pop()](scenarios, vehicle)


def program_family(s: Scenario) -> str:
    """The program that drives a run: ``closed_loop`` (DLC), ``circle`` (ISO 4138 constant
    radius) or ``open_loop`` (runs of several families share a batch, :class:`MixedProgram`)."""
    if s.manoeuvre == "dlc":
        return "closed_loop"
    return "circle" if s.manoeuvre == "circle" else "open_loop"


_PROGRAMS = {"closed_loop": LaneChangeProgram, "circle": CircleProgram,
             "open_loop": OpenLoopProgram}
