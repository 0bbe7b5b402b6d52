"""Powertrain: engine torque map, torque converter, automatic gearbox schedule (vectorized).

The engine drives the pump of a torque converter; the turbine drives the gearbox, the final
drive and an open differential that splits torque equally between the driven wheels. The
converter is what lets the car start from rest (it slips at stall) and is not locked up (no
lock-up clutch is modelled; its slip at cruise is a few per cent, stated in the preset).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from vehicle.batch_params import distinct
from vehicle.params import PowertrainParams

KMH_PER_M_S = 3.6
#: The engaged-gear value of reverse (``gear`` channel and :attr:`PlantState.gear`); 0 is
#: neutral, 1..n the forward gears.
REVERSE_GEAR = -1


@dataclass(frozen=True)
class Powertrain:
    """Vectorized evaluation of one :class:`PowertrainParams` set.

    All methods take and return numpy arrays over a batch of runs.
    """

    p: PowertrainParams

    @cached_property
    def _map(self) -> tuple[np.ndarray, tuple[int, int], float, float, float, float]:
        """The torque map resampled onto a regular grid (steps of 0.01 throttle and 1 rad/s).

        Bilinear interpolation on a regular refinement of a bilinear table is exact wherever a
        fine cell lies inside one original cell, so the resampled map differs from the table
        only within one fine cell of an original breakpoint; a regular grid makes each lookup
        a handful of array operations instead of two searches.
        """
        thr_bp = np.asarray(self.p.throttle_breakpoints, dtype=float)
        spd_bp = np.asarray(self.p.engine_speed_breakpoints_rad_s, dtype=float)
        table = np.asarray(self.p.engine_torque_map_nm, dtype=float)
        thr = np.linspace(thr_bp[0], thr_bp[-1], int(round((thr_bp[-1] - thr_bp[0]) / 0.01)) + 1)
        n_spd = int(np.ceil(spd_bp[-1] - spd_bp[0])) + 1
        spd = np.linspace(spd_bp[0], spd_bp[-1], n_spd)
        by_speed = np.array([np.interp(spd, spd_bp, row) for row in table])
        fine = np.array([np.interp(thr, thr_bp, col) for col in by_speed.T]).T
        t_scale = (len(thr) - 1) / (thr[-1] - thr[0])
        s_scale = (len(spd) - 1) / (spd[-1] - spd[0])
        return np.ascontiguousarray(fine).ravel(), fine.shape, thr[0], t_scale, spd[0], s_scale

    @cached_property
    def ratios(self) -> np.ndarray:
        """Overall ratio (gearbox x final drive) per gear, index 0 = neutral (ratio 0)."""
        return np.concatenate(([0.0], np.asarray(self.p.gear_ratios) * self.p.final_drive_ratio))

    @cached_property
    def _ratio_table(self) -> np.ndarray:
        """Overall ratio by ``gear + 1``: reverse (negative), neutral (0), the forward gears."""
        reverse = self.p.reverse_gear_ratio * self.p.final_drive_ratio
        return np.concatenate(([reverse], self.ratios))

    def ratio(self, gear: np.ndarray) -> np.ndarray:
        """Overall ratio (gearbox x final drive, 1) of the engaged ``gear`` (integer array:
        :data:`REVERSE_GEAR`, 0 neutral, 1..n): negative in reverse, so that the turbine turns
        forwards while the wheels roll backwards."""
        return self._ratio_table[np.asarray(gear) + 1]

    @property
    def n_gears(self) -> int:
        return len(self.p.gear_ratios)

    def engine_torque(self, throttle: np.ndarray, engine_speed: np.ndarray) -> np.ndarray:
        """Engine torque (N m) from the map by bilinear interpolation, clamped at its edges.

        Parameters
        ----------
        throttle : array
            Effective throttle opening, 0..1.
        engine_speed : array
            Engine speed, rad/s.
        """
        return _bilinear(self._map, throttle, engine_speed, self._map[0].__getitem__)

    def effective_throttle(self, throttle: np.ndarray, engine_speed: np.ndarray) -> np.ndarray:
        """Driver throttle plus the idle governor, with fuel cut-off above the maximum speed."""
        idle = np.minimum(np.maximum(
            self.p.idle_controller_gain_s_rad * (self.p.idle_speed_rad_s - engine_speed), 0.0),
            0.3)
        thr = np.maximum(throttle, idle)
        return np.where(engine_speed > self.p.max_engine_speed_rad_s, 0.0, thr)

    def converter(
        self, pump_speed: np.ndarray, turbine_speed: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Torque converter: (pump torque, turbine torque) in N m.

        Pump torque is ``c(SR) omega_pump**2`` with the capacity ``c = 1/K**2`` tabulated over
        the speed ratio ``SR = omega_turbine / omega_pump`` and falling to zero at the coupling
        point SR = 1 (equal speeds transmit nothing); turbine torque is the torque ratio times
        pump torque. When the turbine overruns the pump (coasting) the flow
        reverses: the same law is applied with the roles of pump and turbine swapped and a
        torque ratio of 1, so the converter transmits engine braking.

        The turbine's speed is that of the gearbox input, positive whenever the car rolls the
        way the engaged gear drives it (forwards in a forward gear, backwards in reverse,
        :meth:`ratio`), so the same law serves both directions. A turbine turned backwards
        against the pump (the car rolling against its gear, e.g. backwards in first) is
        treated as held: it takes the stall torque, which brakes that motion.
        """
        sr_bp = np.asarray(self.p.converter_speed_ratio_breakpoints)
        cap_tab = np.asarray(self.p.converter_capacity_nm_s2_rad2)
        tr_tab = np.asarray(self.p.converter_torque_ratio)
        wp = np.maximum(pump_speed, 1e-3)
        wt = np.maximum(turbine_speed, 0.0)
        drive = wt <= wp
        sr = np.where(drive, wt / wp, wp / np.maximum(wt, 1e-3))
        cap = np.interp(sr, sr_bp, cap_tab)
        tr = np.where(drive, np.interp(sr, sr_bp, tr_tab), 1.0)
        fast = np.where(drive, wp, wt)
        t_pump = cap * fast * fast
        t_pump = np.where(drive, t_pump, -t_pump)
        return t_pump, tr * t_pump

    def scheduled_gear(
        self,
        gear: np.ndarray,
        speed_m_s: np.ndarray,
        throttle: np.ndarray,
        time_since_shift_s: np.ndarray,
    ) -> np.ndarray:
        """Gear chosen by the shift schedule (one shift at a time, with hysteresis).

        Upshift from gear g when the vehicle speed exceeds the schedule's speed for g, which is
        interpolated between the zero- and full-throttle curves; downshift when it falls below
        the previous upshift speed minus the hysteresis. No shift within
        ``min_shift_interval_s`` of the last one. Reverse (:data:`REVERSE_GEAR`, selected by
        the driver) is kept: the schedule shifts the forward gears only.
        """
        up0 = np.asarray(self.p.upshift_speed_zero_throttle_kmh)
        up1 = np.asarray(self.p.upshift_speed_full_throttle_kmh)
        thr = np.clip(throttle, 0.0, 1.0)
        v_kmh = speed_m_s * KMH_PER_M_S
        g = np.clip(gear, 1, self.n_gears).astype(int)
        can_up = g < self.n_gears
        idx_up = np.clip(g - 1, 0, len(up0) - 1)
        v_up = up0[idx_up] + thr * (up1[idx_up] - up0[idx_up])
        idx_dn = np.clip(g - 2, 0, len(up0) - 1)
        v_dn = up0[idx_dn] + thr * (up1[idx_dn] - up0[idx_dn]) - self.p.downshift_hysteresis_kmh
        ready = time_since_shift_s >= self.p.min_shift_interval_s
        up = can_up & (v_kmh > v_up) & ready
        down = (g > 1) & (v_kmh < v_dn) & ready
        scheduled = g + up.astype(int) - down.astype(int)
        return np.where(np.asarray(gear) == REVERSE_GEAR, gear, scheduled)

    def gear_for_speed(self, speed_m_s: np.ndarray, throttle: np.ndarray | float = 0.2
                       ) -> np.ndarray:
        """Steady-state gear at a speed and throttle (the gear the schedule settles in)."""
        up0 = np.asarray(self.p.upshift_speed_zero_throttle_kmh)
        up1 = np.asarray(self.p.upshift_speed_full_throttle_kmh)
        v_up = up0 + np.asarray(throttle, dtype=float)[..., None] * (up1 - up0)
        v_kmh = np.asarray(speed_m_s) * KMH_PER_M_S
        return 1 + np.sum(v_kmh[..., None] > v_up, axis=-1)


class PowertrainBatch:
    """Per-run powertrains of a batch (one :class:`PowertrainParams` per run).

    The runs may differ in their engine torque map values, final drive, engine and driveline
    inertia and driven axle (:data:`vehicle.batch_params.PER_RUN_POWERTRAIN_FIELDS`); the map's
    breakpoints, the gearbox, converter and shift schedule are shared, so every method but
    :meth:`engine_torque` and :meth:`ratio` is the shared :class:`Powertrain`'s. Row ``i`` of
    every array argument (its first axis) is run ``i``.

    Parameters
    ----------
    params : sequence of PowertrainParams
        One per run.
    """

    def __init__(self, params) -> None:
        unique, row = distinct(list(params))
        powertrains = [Powertrain(p) for p in unique]
        self.shared = powertrains[0]
        self.p = self.shared.p
        #: index of each run's powertrain in the stacked tables.
        self.row = row
        maps = [pt._map for pt in powertrains]
        if any(m[1:] != maps[0][1:] for m in maps):
            raise ValueError("params: the engine maps of one batch must share their breakpoints")
        self._flat = np.stack([m[0] for m in maps])  # (powertrains, grid points)
        self._ratios = np.stack([pt._ratio_table for pt in powertrains])

    def engine_torque(self, throttle: np.ndarray, engine_speed: np.ndarray) -> np.ndarray:
        """:meth:`Powertrain.engine_torque`, each run on its own map (first axis: runs)."""
        def gather(k: np.ndarray) -> np.ndarray:
            return self._flat[self.row.reshape((-1,) + (1,) * (k.ndim - 1)), k]

        return _bilinear(self.shared._map, throttle, engine_speed, gather)

    def ratio(self, gear: np.ndarray) -> np.ndarray:
        """:meth:`Powertrain.ratio` of each run's engaged gear (integer array (n,))."""
        return self._ratios[self.row, np.asarray(gear) + 1]

    def __getattr__(self, name: str):
        return getattr(self.shared, name)


def _bilinear(grid, throttle: np.ndarray, engine_speed: np.ndarray, gather) -> np.ndarray:
    """Bilinear interpolation on the regular map ``grid`` (:attr:`Powertrain._map`), clamped at
    its edges; ``gather(k)`` reads the map at flat indices ``k``."""
    _, (n_t, n_s), t0, t_scale, s0, s_scale = grid
    u = np.minimum(np.maximum((throttle - t0) * t_scale, 0.0), n_t - 1.000001)
    v = np.minimum(np.maximum((engine_speed - s0) * s_scale, 0.0), n_s - 1.000001)
    i = u.astype(np.intp)
    j = v.astype(np.intp)
    u -= i
    v -= j
    k = i * n_s + j
    t00, t01 = gather(k), gather(k + 1)
    t10, t11 = gather(k + n_s), gather(k + n_s + 1)
    return (1 - u) * (t00 + v * (t01 - t00)) + u * (t10 + v * (t11 - t10))
