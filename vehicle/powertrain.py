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

from vehicle.params import PowertrainParams

KMH_PER_M_S = 3.6


@dataclass(frozen=True)
class Powertrain:
    """Vectorized evaluation of one :class:`PowertrainParams` set.

    All methods take and return numpy arrays over a batch of runs.
    """

    p: PowertrainParams

    @cached_property
    def _map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (
            np.asarray(self.p.throttle_breakpoints, dtype=float),
            np.asarray(self.p.engine_speed_breakpoints_rad_s, dtype=float),
            np.asarray(self.p.engine_torque_map_nm, dtype=float),
        )

    @cached_property
    def ratios(self) -> np.ndarray:
        """Overall ratio (gearbox x final drive) per gear, index 0 = neutral (ratio 0)."""
        return np.concatenate(([0.0], np.asarray(self.p.gear_ratios) * self.p.final_drive_ratio))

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
        thr_bp, spd_bp, table = self._map
        thr = np.clip(throttle, thr_bp[0], thr_bp[-1])
        spd = np.clip(engine_speed, spd_bp[0], spd_bp[-1])
        i = np.clip(np.searchsorted(thr_bp, thr) - 1, 0, len(thr_bp) - 2)
        j = np.clip(np.searchsorted(spd_bp, spd) - 1, 0, len(spd_bp) - 2)
        u = (thr - thr_bp[i]) / (thr_bp[i + 1] - thr_bp[i])
        v = (spd - spd_bp[j]) / (spd_bp[j + 1] - spd_bp[j])
        t00 = table[i, j]
        t01 = table[i, j + 1]
        t10 = table[i + 1, j]
        t11 = table[i + 1, j + 1]
        return (1 - u) * ((1 - v) * t00 + v * t01) + u * ((1 - v) * t10 + v * t11)

    def effective_throttle(self, throttle: np.ndarray, engine_speed: np.ndarray) -> np.ndarray:
        """Driver throttle plus the idle governor, with fuel cut-off above the maximum speed."""
        idle = np.clip(
            self.p.idle_controller_gain_s_rad * (self.p.idle_speed_rad_s - engine_speed), 0.0, 0.3
        )
        thr = np.maximum(throttle, idle)
        return np.where(engine_speed > self.p.max_engine_speed_rad_s, 0.0, thr)

    def converter(
        self, pump_speed: np.ndarray, turbine_speed: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Torque converter: (pump torque, turbine torque) in N m.

        Pump torque is ``(omega_pump / K(SR))**2`` with the capacity factor ``K`` tabulated
        over the speed ratio ``SR = omega_turbine / omega_pump``; turbine torque is the torque
        ratio times pump torque. When the turbine overruns the pump (coasting) the flow
        reverses: the same law is applied with the roles of pump and turbine swapped and a
        torque ratio of 1, so the converter transmits engine braking.
        """
        sr_bp = np.asarray(self.p.converter_speed_ratio_breakpoints)
        k_tab = np.asarray(self.p.converter_capacity_factor)
        tr_tab = np.asarray(self.p.converter_torque_ratio)
        wp = np.maximum(pump_speed, 1e-3)
        wt = np.maximum(turbine_speed, 0.0)
        drive = wt <= wp
        sr = np.where(drive, wt / wp, wp / np.maximum(wt, 1e-3))
        k = np.interp(sr, sr_bp, k_tab)
        tr = np.where(drive, np.interp(sr, sr_bp, tr_tab), 1.0)
        fast = np.where(drive, wp, wt)
        t_pump = (fast / k) ** 2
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
        ``min_shift_interval_s`` of the last one.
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
        return g + up.astype(int) - down.astype(int)

    def gear_for_speed(self, speed_m_s: np.ndarray, throttle: float = 0.2) -> np.ndarray:
        """Steady-state gear at a speed (the gear the schedule settles in), for initial states."""
        up0 = np.asarray(self.p.upshift_speed_zero_throttle_kmh)
        up1 = np.asarray(self.p.upshift_speed_full_throttle_kmh)
        v_up = up0 + throttle * (up1 - up0)
        v_kmh = np.asarray(speed_m_s) * KMH_PER_M_S
        return 1 + np.sum(v_kmh[..., None] > v_up, axis=-1)
