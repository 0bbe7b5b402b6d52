"""The truth plant: a four-wheel vehicle with roll, wheel spin, transient tyres and powertrain.

Degrees of freedom (per run, vectorized over a batch): planar position and heading; body
longitudinal, lateral and yaw velocity; sprung-mass roll angle and rate (about a roll axis
through the front and rear roll centres, coupled to the lateral motion); four wheel spin
speeds; per-wheel transient longitudinal and lateral slip (first-order relaxation lengths);
engine speed (torque converter, automatic gearbox with a shift schedule and a reverse gear
(:data:`vehicle.powertrain.REVERSE_GEAR`, a negative ratio), open differential);
two first-order filtered accelerations that drive the quasi-static load transfer (a stand-in
for pitch and suspension lag, time constant :data:`LOAD_TRANSFER_TAU_S`).

Axes: ISO 8855 body axes, x forward, y left, z up; yaw positive counter-clockwise seen from
above; roll positive right side down (so a left turn, ay > 0, rolls the body positive).
Wheel order everywhere: FL, FR, RL, RR (:data:`WHEELS`).

Integration: fixed step (1 ms by default) semi-implicit Euler. Forces are evaluated from the
current state; velocities and wheel speeds are advanced first, and the slip states are then
advanced with the new velocities. This symplectic ordering keeps the stiff tyre-spring and
wheel-spin oscillations stable at 1 ms. Brake and rolling-resistance torques act as Coulomb
friction on the wheel (they can stop a wheel but never reverse it), so braking at a standstill
cannot produce a wheel speed of the other sign; a braked car that has come to rest is held
still, whichever way it was rolling (the hold is symmetric in the direction of travel).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from vehicle.batch_params import check_batch, distinct, per_run
from vehicle.params import GRAVITY_M_S2, TyreParams, VehicleParams
from vehicle.plant_params import COLUMNS, run_properties
from vehicle.powertrain import Powertrain, PowertrainBatch
from vehicle.tyre import TyreBatch, tyre_forces

WHEELS = ("fl", "fr", "rl", "rr")
LOAD_TRANSFER_TAU_S = 0.05
#: below this speed (m/s) the slip-state decay uses this speed instead, so tyre forces relax
#: to zero at a standstill instead of oscillating undamped.
LOW_SPEED_M_S = 1.0
#: below this speed (m/s) a braked car whose wheels are stopped is held still (static
#: friction): without it the relaxation states, which keep the last sliding force for a
#: relaxation length, would push the stopped car backwards.
HOLD_SPEED_M_S = 0.1
#: cycle of the transmission controller (shift decisions), s.
TCU_PERIOD_S = 0.01


@dataclass
class PlantState:
    """State of a batch of ``n`` runs; arrays of shape (n,) or (n, 4) for per-wheel states."""

    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    vx_m_s: np.ndarray
    vy_m_s: np.ndarray
    yaw_rate_rad_s: np.ndarray
    roll_rad: np.ndarray
    roll_rate_rad_s: np.ndarray
    wheel_speed_rad_s: np.ndarray
    slip_long: np.ndarray
    slip_lat: np.ndarray
    engine_speed_rad_s: np.ndarray
    gear: np.ndarray
    time_since_shift_s: np.ndarray
    ax_filt_m_s2: np.ndarray
    ay_filt_m_s2: np.ndarray

    def copy(self) -> PlantState:
        return PlantState(**{f.name: getattr(self, f.name).copy() for f in fields(self)})

    def is_finite(self) -> np.ndarray:
        """Per-run flag: every state finite."""
        ok = np.ones(self.vx_m_s.shape, dtype=bool)
        for f in fields(self):
            v = getattr(self, f.name)
            ok &= np.isfinite(v).reshape(v.shape[0], -1).all(axis=1)
        return ok


@dataclass
class PlantOutputs:
    """Per-step outputs the simulator records (arrays of shape (n,) or (n, 4))."""

    ax_m_s2: np.ndarray  # kinematic acceleration at the CoG, body x
    ay_m_s2: np.ndarray  # kinematic acceleration at the CoG, body y
    #: lateral acceleration of the whole car's CoG ((tyre forces + gravity) / mass), body y;
    #: differs from ``ay_m_s2`` (that of the roll axis) by the sprung mass's roll acceleration.
    ay_cog_m_s2: np.ndarray
    imu_ax_m_s2: np.ndarray  # specific force measured by the body IMU along its x axis
    imu_ay_m_s2: np.ndarray  # ... along its y axis (roll tilts gravity into it)
    fz_n: np.ndarray
    fx_n: np.ndarray
    fy_n: np.ndarray
    road_wheel_angle_rad: np.ndarray  # (n, 4)


class Plant:
    """The vectorized vehicle model for one :class:`VehicleParams` set, or one set per run.

    Parameters
    ----------
    params : VehicleParams or sequence of VehicleParams
        Vehicle, tyre, powertrain and brake parameters: shared by every run of a batch, or
        one set per run (row) of the batch. Per-run sets may be different cars and their
        perturbed variants; they must share what :func:`vehicle.batch_params.batch_key`
        names (the code paths and table layouts).

    Raises
    ------
    ValueError
        Per-run sets that differ in a shared parameter (the message names it).
    """

    def __init__(self, params: VehicleParams | Sequence[VehicleParams]) -> None:
        if isinstance(params, VehicleParams):
            vehicles = [params]
        else:
            vehicles = list(params)
            if not vehicles:
                raise ValueError("params: expected at least one VehicleParams")
            check_batch(vehicles)
        p = vehicles[0]
        self.p = p  # the shared parameters (and, for one set, all of them)
        self.side = np.array([-1.0, 1.0, -1.0, 1.0])  # tyre mounting: -1 left, +1 right
        # Every car with the same tyre on both axles: the relaxation lengths are one number per
        # run (else one per wheel).
        self.one_tyre = all(v.same_tyre_on_both_axles for v in vehicles)
        # Everything the step reads from the parameters: a float (or per-wheel array) shared
        # by the batch, or an array over its runs (a column per wheel) where the runs differ.
        unique, row = distinct(vehicles)
        derived = [run_properties(v, self.one_tyre) for v in unique]
        rows = [derived[i] for i in row]
        for name in rows[0]:
            if name not in ("mass_matrix_inv", "driven_idx", "free_idx"):
                setattr(self, name, per_run([r[name] for r in rows], column=name in COLUMNS))
        self.mass_kg: float | np.ndarray
        self.sprung_mass_kg: float | np.ndarray
        self.yaw_inertia_kgm2: float | np.ndarray
        self.roll_inertia_kgm2: float | np.ndarray
        self.wheelbase_m: float | np.ndarray
        self.cog_height_m: float | np.ndarray
        self.track_front_m: float | np.ndarray
        self.steering_ratio: float | np.ndarray
        self.h_roll_arm: float | np.ndarray
        self.cog_roll_lever_m: float | np.ndarray
        self.drag_area_factor: float | np.ndarray
        self.wheel_radius_m: float | np.ndarray
        self.wheel_radius_col_m: float | np.ndarray
        self.rolling_resistance_col: float | np.ndarray
        self.max_brake_torque_col_nm: float | np.ndarray
        self.engine_inertia_kgm2: float | np.ndarray
        self.driveline_efficiency: float | np.ndarray
        self.relax_long_m: float | np.ndarray
        self.relax_lat_m: float | np.ndarray
        self.wheel_x: np.ndarray
        self.wheel_y: np.ndarray
        self.fz_static: np.ndarray
        self.lat_geom: np.ndarray
        self.k_roll: np.ndarray
        self.c_roll: np.ndarray
        self.track: np.ndarray
        self.wheel_inertia: np.ndarray
        self.brake_share: np.ndarray
        self.driven_share: np.ndarray
        #: entries (0, 0), (0, 1), (1, 0), (1, 1) of the lateral/roll mass matrix's inverse.
        self.mass_matrix_inv: tuple[float | np.ndarray, ...] = tuple(
            per_run([r["mass_matrix_inv"][i] for r in rows]) for i in range(4))
        # Driven and free wheels: column indices (2,), or per run (n, 2) when the batch mixes
        # front- and rear-driven cars.
        for name in ("driven_idx", "free_idx"):
            first = rows[0][name]
            same = all(np.array_equal(r[name], first) for r in rows)
            setattr(self, name, first if same else np.stack([r[name] for r in rows]))
        self.driven_idx: np.ndarray
        self.free_idx: np.ndarray
        self.k_roll_sum = np.sum(self.k_roll, axis=-1)
        self.c_roll_sum = np.sum(self.c_roll, axis=-1)
        if all(v.powertrain == p.powertrain for v in vehicles):
            self.pt: Powertrain | PowertrainBatch = Powertrain(p.powertrain)
        else:
            self.pt = PowertrainBatch([v.powertrain for v in vehicles])
        # One tyre-law call for the four wheels of every run: the shared tyre, or each run's
        # front and rear tyres (a tyre per axle, or a batch of several cars or variants).
        tf = p.tyre_front
        self.tyre_law: TyreParams | TyreBatch = tf
        if any(v.tyre_front is not tf or v.tyre_rear is not tf for v in vehicles):
            self.tyre_law = TyreBatch([v.tyre_front for v in vehicles],
                                      [v.tyre_rear for v in vehicles])

    def wheels(self, values: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Columns ``idx`` (:attr:`driven_idx` or :attr:`free_idx`) of per-wheel ``values``
        (n, 4)."""
        return values[:, idx] if idx.ndim == 1 else np.take_along_axis(values, idx, axis=1)

    def tyre_forces(self, kappa: np.ndarray, alpha: np.ndarray | float, fz: np.ndarray,
                    mu: np.ndarray | float, **kw) -> tuple[np.ndarray, np.ndarray]:
        """:func:`vehicle.tyre.tyre_forces` of the four wheels (last axis FL, FR, RL, RR),
        each axle with its own tyre (one call, :class:`vehicle.tyre.TyreBatch`); arguments as
        there (``mu`` broadcast against ``fz``)."""
        return tyre_forces(kappa, alpha, fz, mu, self.tyre_law, self.side, **kw)

    # ------------------------------------------------------------------ initial state
    def steady_state(self, speed_m_s: np.ndarray) -> PlantState:
        """Straight running at ``speed_m_s`` (m/s) in equilibrium (see :meth:`cruise_point`)."""
        return self.cruise_point(speed_m_s)[0]

    def cruise_point(
        self, speed_m_s: np.ndarray,
        gravity: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> tuple[PlantState, np.ndarray]:
        """Equilibrium of straight running at constant speed, and the throttle that holds it.

        The gear is the one the schedule holds at the throttle found. Tyre forces balance the
        aerodynamic drag; each wheel's slip is solved (Newton on the tyre law) for the force it
        must carry (free wheels: rolling resistance; driven wheels: the rest); the driven
        wheels' torque fixes the turbine torque; the converter's speed ratio and the engine
        speed follow from its capacity law, and the throttle from inverting the engine map.
        At zero speed the car stands in gear with the engine at idle.

        ``gravity`` (as in :meth:`step`, heading along the road's x axis): on a grade the
        tyres also carry the slope's force and the loads start transferred by it; the
        load-transfer filters start at the specific force. (A bank has no straight-running
        equilibrium without steering: it only sets the filters' start.)

        Returns
        -------
        state : PlantState
        throttle : ndarray (n,)
            Driver throttle that holds the speed, 0..1.
        """
        pt = self.pt
        v = np.asarray(speed_m_s, dtype=float)
        n = v.shape[0]
        z = np.zeros(n)
        gear = pt.gear_for_speed(v).astype(int)
        slope = None
        ax0, ay0 = z.copy(), z.copy()
        if gravity is not None:
            g_px, g_py, g_n = (np.broadcast_to(np.asarray(g, dtype=float), (n,)) for g in gravity)
            ax0, ay0 = -g_px, -g_py  # specific force of a car at rest or cruising
            dfz = self.mass_kg * ax0 * self.cog_height_m / self.wheelbase_m / 2
            fz = self.fz_static * (g_n / GRAVITY_M_S2)[:, None] + np.array(
                [-1.0, -1.0, 1.0, 1.0]) * dfz[:, None]
            slope = (-self.mass_kg * g_px, fz)
        for _ in range(3):  # the gear depends on the throttle it needs: iterate to agreement
            omega, kappa, engine, throttle = self._cruise_in_gear(v, gear, slope)
            new_gear = pt.gear_for_speed(v, throttle).astype(int)
            if (new_gear == gear).all():
                break
            gear = new_gear
        state = PlantState(
            x_m=z.copy(), y_m=z.copy(), yaw_rad=z.copy(), vx_m_s=v.copy(), vy_m_s=z.copy(),
            yaw_rate_rad_s=z.copy(), roll_rad=z.copy(), roll_rate_rad_s=z.copy(),
            wheel_speed_rad_s=omega, slip_long=kappa, slip_lat=np.zeros((n, 4)),
            engine_speed_rad_s=engine, gear=gear,
            time_since_shift_s=np.full(n, 10.0), ax_filt_m_s2=ax0, ay_filt_m_s2=ay0,
        )
        return state, throttle

    def _cruise_in_gear(self, v: np.ndarray, gear: np.ndarray,
                        slope: tuple[np.ndarray, np.ndarray] | None = None):
        """Wheel speeds, slips, engine speed and throttle of straight cruise in ``gear``;
        ``slope``: (the grade's resisting force in N, the wheel loads in N) on a tilted road."""
        p, pt = self.p, self.pt
        R = self.wheel_radius_col_m
        n = v.shape[0]
        fz = np.broadcast_to(self.fz_static, (n, 4))
        drag = self.drag_area_factor * v * v
        if slope is not None:
            drag = drag + slope[0]
            fz = slope[1]
        t_roll = self.rolling_resistance_col * fz * R
        moving = v > 0
        fx_free = self.wheels(np.where(moving[:, None], -t_roll / R, 0.0), self.free_idx)
        fx = np.zeros((n, 4))
        driven_fx = ((drag - fx_free.sum(axis=1)) / self.driven_idx.shape[-1])[:, None]
        if self.free_idx.ndim == 1:
            fx[:, self.free_idx] = fx_free
            fx[:, self.driven_idx] = driven_fx
        else:
            np.put_along_axis(fx, self.free_idx, fx_free, axis=1)
            np.put_along_axis(fx, self.driven_idx, driven_fx, axis=1)
        fx = np.where(moving[:, None], fx, 0.0)
        kappa = np.zeros((n, 4))
        for _ in range(8):  # Newton on Fx(kappa) = fx; the tyre law is smooth near zero slip
            f0 = self.tyre_forces(kappa, 0.0, fz, 1.0)[0]
            f1 = self.tyre_forces(kappa + 1e-6, 0.0, fz, 1.0)[0]
            kappa = kappa - (f0 - fx) / ((f1 - f0) / 1e-6)
        kappa = np.where(moving[:, None], kappa, 0.0)
        omega = v[:, None] * (1.0 + kappa) / R
        ratio = pt.ratio(gear)
        wd = self.wheels(omega, self.driven_idx).mean(axis=1)
        t_axle = self.wheels((fx + np.where(moving[:, None], t_roll / R, 0.0)) * R,
                             self.driven_idx).sum(axis=1)
        t_turbine = t_axle / (ratio * self.driveline_efficiency)
        turbine = ratio * wd
        # Converter: scan engine speeds for the one whose turbine torque matches.
        idle = p.powertrain.idle_speed_rad_s
        top = p.powertrain.max_engine_speed_rad_s
        cand = np.linspace(0.0, 1.0, 2001)[None, :] * (top - idle) + idle  # (1, m)
        cand = np.maximum(cand, turbine[:, None] * 1.0001)
        _, tt = pt.converter(cand, np.broadcast_to(turbine[:, None], cand.shape))
        j = np.argmin(np.abs(tt - t_turbine[:, None]), axis=1)
        engine = cand[np.arange(n), j]
        engine = np.where(moving, engine, idle)
        t_pump = pt.converter(engine, turbine)[0]
        thr = np.linspace(0.0, 1.0, 1001)[None, :]
        te = pt.engine_torque(pt.effective_throttle(thr, engine[:, None]), engine[:, None])
        throttle = thr[0, np.argmin(np.abs(te - t_pump[:, None]), axis=1)]
        throttle = np.where(moving, throttle, 0.0)
        return omega, kappa, engine, throttle

    def cog_lateral_velocity(self, s: PlantState) -> np.ndarray:
        """Lateral velocity (m/s) of the whole car's CoG, body frame.

        ``vy_m_s`` is the velocity of the non-rolling frame on the roll axis; the sprung mass
        swings about that axis (roll positive right side down moves its CoG to -y), so the CoG
        of the whole car moves at ``vy - (m_s / m) h phi_dot``.
        """
        return s.vy_m_s - self.cog_roll_lever_m * s.roll_rate_rad_s

    # ------------------------------------------------------------------ kinematics
    def road_wheel_angles(self, steering_wheel_angle: np.ndarray) -> np.ndarray:
        """Per-wheel steer angle (rad), shape (n, 4), Ackermann blended by its fraction."""
        delta = steering_wheel_angle / self.steering_ratio
        out = np.zeros(delta.shape + (4,))
        f = self.p.ackermann_fraction
        if f > 0:
            L, t = self.wheelbase_m, self.track_front_m
            tan_d = np.tan(delta)
            d_left = np.arctan2(L * tan_d, L - 0.5 * t * tan_d)
            d_right = np.arctan2(L * tan_d, L + 0.5 * t * tan_d)
            out[:, 0] = (1 - f) * delta + f * d_left
            out[:, 1] = (1 - f) * delta + f * d_right
        else:
            out[:, 0] = delta
            out[:, 1] = delta
        return out

    def _wheel_velocities(
        self, s: PlantState, cos_d: np.ndarray, sin_d: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Wheel-centre velocity in each wheel's frame: (longitudinal, lateral), m/s."""
        vxw = s.vx_m_s[:, None] - s.yaw_rate_rad_s[:, None] * self.wheel_y
        vyw = s.vy_m_s[:, None] + s.yaw_rate_rad_s[:, None] * self.wheel_x
        return vxw * cos_d + vyw * sin_d, -vxw * sin_d + vyw * cos_d

    def wheel_loads(self, s: PlantState, g_normal_m_s2: np.ndarray | None = None) -> np.ndarray:
        """Vertical wheel loads (N), shape (n, 4), never negative.

        ``g_normal_m_s2`` (n,): gravity's component along the road normal on a tilted road
        (default: flat, ``g``); the filtered accelerations are then specific forces.
        """
        dfz_long = self.mass_kg * s.ax_filt_m_s2 * self.cog_height_m / self.wheelbase_m / 2
        roll_moment = (self.k_roll * s.roll_rad[:, None]
                       + self.c_roll * s.roll_rate_rad_s[:, None])
        dfz_lat = (roll_moment + self.lat_geom * s.ay_filt_m_s2[:, None]) / self.track
        fz = np.empty(s.wheel_speed_rad_s.shape)
        fz0 = (self.fz_static if g_normal_m_s2 is None
               else self.fz_static * (g_normal_m_s2 / GRAVITY_M_S2)[:, None])
        fz[:, 0] = fz0[..., 0] - dfz_long - dfz_lat[:, 0]
        fz[:, 1] = fz0[..., 1] - dfz_long + dfz_lat[:, 0]
        fz[:, 2] = fz0[..., 2] + dfz_long - dfz_lat[:, 1]
        fz[:, 3] = fz0[..., 3] + dfz_long + dfz_lat[:, 1]
        return np.maximum(fz, 0.0)

    # ------------------------------------------------------------------ one step
    def step(
        self,
        s: PlantState,
        steering_wheel_angle: np.ndarray,
        throttle: np.ndarray,
        brake: np.ndarray,
        mu: np.ndarray,
        dt: float,
        tcu_due: bool = True,
        gravity: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> PlantOutputs:
        """Advance ``s`` in place by ``dt`` seconds and return this step's outputs.

        Parameters
        ----------
        s : PlantState
            Batch state, modified in place.
        steering_wheel_angle : array (n,)
            Steering-wheel angle, rad (+ left).
        throttle, brake : array (n,)
            Driver pedals, 0..1.
        mu : array (n,) or (n, 4)
            Road friction under the car, or under each wheel, > 0.
        dt : float
            Step, s.
        tcu_due : bool
            Whether the transmission controller runs this step (it runs on its own cycle,
            :data:`TCU_PERIOD_S`; the caller decides).
        gravity : (array (n,), array (n,), array (n,)), optional
            On a tilted road (:class:`vehicle.road.RoadBatch`): gravity per unit mass along
            the road plane's x and y axes and along its normal, m/s^2. None: flat road (the
            equations are then exactly those of the flat plant).
        """
        R = self.wheel_radius_col_m
        delta = self.road_wheel_angles(steering_wheel_angle)
        cos_d, sin_d = np.cos(delta), np.sin(delta)
        if gravity is not None:
            # In-plane gravity in body axes (the body's heading in the road plane is its yaw).
            g_px, g_py, g_n = gravity
            c_yaw, s_yaw = np.cos(s.yaw_rad), np.sin(s.yaw_rad)
            g_x = g_px * c_yaw + g_py * s_yaw
            g_y = -g_px * s_yaw + g_py * c_yaw
            fz = self.wheel_loads(s, g_n)
        else:
            fz = self.wheel_loads(s)
        mu_w = mu[:, None] if mu.ndim == 1 else mu

        # Tyre forces from the transient slip states.
        fx_w, fy_w = self.tyre_forces(s.slip_long, s.slip_lat, fz, mu_w,
                                      alpha_is_tangent=True, check_inputs=False)
        fx_b = fx_w * cos_d - fy_w * sin_d
        fy_b = fx_w * sin_d + fy_w * cos_d

        # Body.
        v = s.vx_m_s
        drag = self.drag_area_factor * v * np.abs(v)
        fx_sum = fx_b.sum(axis=1) - drag
        fy_sum = fy_b.sum(axis=1)
        mz = (self.wheel_x * fy_b - self.wheel_y * fx_b).sum(axis=1)
        m, ms, h = self.mass_kg, self.sprung_mass_kg, self.h_roll_arm
        r = s.yaw_rate_rad_s
        dvx = fx_sum / m + r * s.vy_m_s
        rhs_lat = fy_sum - m * r * v
        if gravity is None:
            rhs_roll = (ms * h * r * v + ms * GRAVITY_M_S2 * h * np.sin(s.roll_rad)
                        - self.k_roll_sum * s.roll_rad - self.c_roll_sum * s.roll_rate_rad_s)
        else:
            # Gravity acts on the whole mass in the plane; on the sprung mass, its in-plane
            # lateral part rolls the body about the roll axis (-ms h g_y: downhill side down)
            # and its normal part is what the rolled body's weight leans with.
            dvx = dvx + g_x
            rhs_lat = rhs_lat + m * g_y
            rhs_roll = (ms * h * r * v + ms * g_n * h * np.sin(s.roll_rad) - ms * h * g_y
                        - self.k_roll_sum * s.roll_rad - self.c_roll_sum * s.roll_rate_rad_s)
        mi00, mi01, mi10, mi11 = self.mass_matrix_inv
        dvy = mi00 * rhs_lat + mi01 * rhs_roll
        droll_rate = mi10 * rhs_lat + mi11 * rhs_roll
        dr = mz / self.yaw_inertia_kgm2
        # A braked car at rest is held by static friction (see HOLD_SPEED_M_S): it does not
        # move, whatever the tyre states or a slope say; only its body rolls on the springs.
        # (Whether the road's friction could hold it on that slope is not checked.)
        held0 = ((brake > 0.05) & (np.abs(v) < HOLD_SPEED_M_S)
                 & (s.wheel_speed_rad_s == 0.0).all(axis=1))
        if held0.any():
            dvx = np.where(held0, 0.0, dvx)
            dvy = np.where(held0, 0.0, dvy)
            dr = np.where(held0, 0.0, dr)
            droll_rate = np.where(held0, rhs_roll / self.roll_inertia_kgm2, droll_rate)
        ax = dvx - r * s.vy_m_s
        ay = dvy + r * v
        # Specific force (what an accelerometer and the load transfer feel): minus gravity.
        ax_spec, ay_spec = (ax, ay) if gravity is None else (ax - g_x, ay - g_y)

        # Powertrain: engine -> converter -> gearbox -> open differential.
        ratio = self.pt.ratio(s.gear)
        wd = self.wheels(s.wheel_speed_rad_s, self.driven_idx)
        w_driven = 0.5 * (wd[:, 0] + wd[:, 1])
        turbine = ratio * w_driven
        thr_eff = self.pt.effective_throttle(throttle, s.engine_speed_rad_s)
        t_engine = self.pt.engine_torque(thr_eff, s.engine_speed_rad_s)
        t_pump, t_turbine = self.pt.converter(s.engine_speed_rad_s, turbine)
        eff = np.where(t_turbine >= 0, self.driveline_efficiency,
                       1.0 / self.driveline_efficiency)
        t_axle = t_turbine * ratio * eff
        t_drive = self.driven_share * t_axle[:, None]

        # Wheels: drive and tyre torque explicitly, brakes and rolling resistance as Coulomb
        # friction (applied after, limited to stopping the wheel).
        t_brake = (brake[:, None] * self.max_brake_torque_col_nm * self.brake_share
                   + self.rolling_resistance_col * fz * R)
        w_free = s.wheel_speed_rad_s + dt * (t_drive - fx_w * R) / self.wheel_inertia
        w_new = np.sign(w_free) * np.maximum(np.abs(w_free) - dt * t_brake / self.wheel_inertia,
                                             0.0)

        # Advance everything but the slip states.
        s.engine_speed_rad_s = np.maximum(
            s.engine_speed_rad_s + dt * (t_engine - t_pump) / self.engine_inertia_kgm2,
            0.0,
        )
        s.wheel_speed_rad_s = w_new
        s.vx_m_s = v + dt * dvx
        s.vy_m_s = s.vy_m_s + dt * dvy
        s.yaw_rate_rad_s = r + dt * dr
        s.roll_rate_rad_s = s.roll_rate_rad_s + dt * droll_rate
        s.roll_rad = s.roll_rad + dt * s.roll_rate_rad_s
        c, sn = np.cos(s.yaw_rad), np.sin(s.yaw_rad)
        s.x_m = s.x_m + dt * (s.vx_m_s * c - s.vy_m_s * sn)
        s.y_m = s.y_m + dt * (s.vx_m_s * sn + s.vy_m_s * c)
        s.yaw_rad = s.yaw_rad + dt * s.yaw_rate_rad_s
        s.ax_filt_m_s2 = s.ax_filt_m_s2 + dt / LOAD_TRANSFER_TAU_S * (ax_spec - s.ax_filt_m_s2)
        s.ay_filt_m_s2 = s.ay_filt_m_s2 + dt / LOAD_TRANSFER_TAU_S * (ay_spec - s.ay_filt_m_s2)

        # Slip states with the new velocities (semi-implicit).
        v_long, v_lat = self._wheel_velocities(s, cos_d, sin_d)
        v_eff = np.maximum(np.abs(v_long), LOW_SPEED_M_S)
        s.slip_long = s.slip_long + dt / self.relax_long_m * (
            (s.wheel_speed_rad_s * R - v_long) - v_eff * s.slip_long)
        s.slip_lat = s.slip_lat + dt / self.relax_lat_m * (
            v_lat - v_eff * s.slip_lat)

        # Gearbox decision for the next cycle (speed seen by the TCU: non-driven wheels).
        if tcu_due:
            wn = self.wheels(s.wheel_speed_rad_s, self.free_idx)
            v_tcu = 0.5 * (wn[:, 0] + wn[:, 1]) * self.wheel_radius_m
            new_gear = self.pt.scheduled_gear(s.gear, v_tcu, throttle, s.time_since_shift_s)
            shifted = new_gear != s.gear
            s.time_since_shift_s = np.where(shifted, 0.0, s.time_since_shift_s + TCU_PERIOD_S)
            s.gear = new_gear

        held = ((brake > 0.05) & (np.abs(s.vx_m_s) < HOLD_SPEED_M_S)
                & (s.wheel_speed_rad_s == 0.0).all(axis=1))
        if held.any():
            for name in ("vx_m_s", "vy_m_s", "yaw_rate_rad_s"):
                setattr(s, name, np.where(held, 0.0, getattr(s, name)))
            s.slip_long = np.where(held[:, None], 0.0, s.slip_long)
            s.slip_lat = np.where(held[:, None], 0.0, s.slip_lat)

        # The IMU rides on the sprung mass at its CoG: it feels the roll acceleration about the
        # roll axis and, tilted by the roll angle, a component of gravity.
        g_n_imu = GRAVITY_M_S2 if gravity is None else g_n
        imu_ay = ((ay_spec - self.h_roll_arm * droll_rate) * np.cos(s.roll_rad)
                  + g_n_imu * np.sin(s.roll_rad))
        ay_cog = fy_sum / m if gravity is None else fy_sum / m + g_y
        return PlantOutputs(ax_m_s2=ax, ay_m_s2=ay, ay_cog_m_s2=ay_cog,
                            imu_ax_m_s2=ax_spec, imu_ay_m_s2=imu_ay, fz_n=fz, fx_n=fx_w, fy_n=fy_w,
                            road_wheel_angle_rad=delta)
