"""The sine with dwell's throttle release (FMVSS 126 S7.9, UN R140): the driver lets go of the
throttle when the steering starts and the car coasts; other runs keep their speed control."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle.grids import slowly_increasing_steer_angle_rad
from vehicle.manoeuvres import RUN_IN_S, Scenario
from vehicle.params import GRAVITY_M_S2, load_vehicle
from vehicle.profiles import (
    sine_dwell_steer,
    sine_dwell_yaw_ratios,
    throttle_release_s,
)
from vehicle.simulate import simulate_batch

VP = load_vehicle("sedan_d")


def test_release_time_is_the_steering_start_of_the_sine_with_dwell_only():
    assert throttle_release_s("sine_dwell") == RUN_IN_S
    for kind in ("jturn", "sine", "slalom", "brake_in_turn", "reverse", "dlc"):
        assert throttle_release_s(kind) == math.inf


@pytest.mark.slow
def test_sine_dwell_coasts_from_the_steering_start_and_a_batched_jturn_is_untouched():
    """80 km/h, 5 x the 0.3 g angle. Before the steer the speed controller holds 80 km/h with
    the throttle open; from the steering start on both pedals are at 0 exactly, so the speed
    can only fall: every coasting force (rolling resistance f_rr m g, drag, engine braking,
    cornering drag) takes energy out, and rolling resistance alone removes at least
    f_rr g per second of speed. The steering is still the definition's, and at 5 x this
    plant meets both FMVSS 126 yaw-rate criteria (measured 0.07 and 0.0003). A J-turn in the
    same batch gives the same bits as alone (the override is per run)."""
    amp = math.degrees(5.0 * slowly_increasing_steer_angle_rad(VP))
    sd = Scenario(manoeuvre="sine_dwell", speed_kmh=80.0, mu=1.0, steering_wheel_angle_deg=amp,
                  seed=1)
    jt = Scenario(manoeuvre="jturn", speed_kmh=80.0, mu=1.0, steering_wheel_angle_deg=30.0,
                  duration_s=sd.record_duration_s, seed=2)
    both = simulate_batch([sd, jt], VP)
    t = both.t
    thr, brake = both.diagnostics["throttle"], both.diagnostics["brake"]
    before, after = (t > 0.1) & (t < RUN_IN_S), t >= RUN_IN_S
    assert (thr[0, before] > 0.05).all()  # cruising at 80 km/h needs throttle
    assert (thr[0, after] == 0.0).all() and (brake[0, after] == 0.0).all()
    # The release is in the recorded throttle at the 1 kHz sensor rate too.
    k0 = int(round(RUN_IN_S / (both.t_ideal[1] - both.t_ideal[0])))
    assert (both.ideal["throttle"][0, k0:] == 0.0).all()
    assert both.ideal["throttle"][0, k0 - 1] > 0.05
    # Coasting: the speed falls by at least what rolling resistance alone takes.
    speed = np.hypot(both.truth["true_vx"][0], both.truth["true_vy"][0])
    k = int(np.searchsorted(t, RUN_IN_S))
    f_rr = VP.rolling_resistance_coefficient
    assert speed[-1] <= speed[k] - f_rr * GRAVITY_M_S2 * (t[-1] - t[k])
    assert speed[k] == pytest.approx(80 / 3.6, abs=0.05)
    # The steering is the definition's; the criteria hold at this amplitude.
    sw = both.diagnostics["steering_wheel_angle"][0]
    expected = sine_dwell_steer(np.maximum(t - RUN_IN_S, 0.0), math.radians(amp))
    assert np.abs(sw - expected).max() < 1e-9
    r1, r175 = sine_dwell_yaw_ratios(t, both.truth["true_yaw_rate"][0], RUN_IN_S)
    assert r1 <= 0.35 and r175 <= 0.20
    # The J-turn beside it: speed-controlled throughout, bit for bit as alone.
    assert (thr[1, after] > 0.0).any()
    alone = simulate_batch([jt], VP)
    for key, value in alone.truth.items():
        np.testing.assert_array_equal(both.truth[key][1], value[0], err_msg=key)
