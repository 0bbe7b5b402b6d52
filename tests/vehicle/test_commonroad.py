"""Cross-check of the truth plant against an independent implementation: CommonRoad's multi-body
model (``commonroad-vehicle-models``, module ``vehiclemodels``, ``vehicle_dynamics_mb``) with its
BMW 320i set, and our plant with the same car (preset ``bmw_320i``, derived from that set).

The manoeuvre is a step steer in the linear range: the road-wheel angle ramps at CommonRoad's
steering-rate limit, 0.4 rad/s, to 0.02 rad at 60 km/h and to 0.01 rad at 90 km/h (0.22 g and
0.24 g in steady state), then holds for 4 s. Our plant runs it as a J-turn after its 2 s run-in;
CommonRoad starts from ``init_mb``, drives straight for 3 s to settle its heave and pitch, then
steers. Both hold the same speed: CommonRoad's acceleration input tracks our plant's recorded
``true_vx`` (which our speed controller holds to within 0.2 %), to within 0.01 m/s.

Axes. CommonRoad uses SAE axes (x forward, y right, z down), so its positive steer is a right
turn; ours are ISO (y left, z up), positive steer a left turn. The two runs are mirror images:
yaw rate and lateral velocity have the same sign and size in both, roll the opposite sign.

Where the lateral velocity is taken. CommonRoad's ``x[10]`` is the lateral velocity of the
*sprung* mass's CoG; its unsprung masses have their own (``x[15]``, ``x[20]``). Our plant's
``true_vy`` is the whole car's CoG (:meth:`vehicle.plant.Plant.cog_lateral_velocity`: the roll
axis frame's ``vy`` minus ``(m_s / m) h phi'``). In steady state ``phi' = 0`` and all these
points move alike; while the body rolls they differ by up to 0.07 m/s here, so the transient is
compared at the whole car's CoG (:func:`commonroad_cog_vy` for CommonRoad), at the sprung CoG's
x-station, which is our plant's CoG (see the preset on a and b).

Two model differences, both measured below:

- Camber, taken out. Our plant has none. CommonRoad's tyre multiplies its zero-camber shifts by
  ``sign(gamma)`` (a side-force step of 0.022 Fz per tyre whenever the camber changes sign, which
  makes its car wander by +-0.0016 rad/s of yaw rate and +-0.026 m/s of lateral velocity at zero
  steer) and, as far as we can tell, applies ISO-signed camber coefficients in SAE axes, so that
  its camber force points into the turn (+0.04 to +0.06 Fz per tyre at 0.5 g) instead of out of
  it. Its camber terms (:data:`CAMBER_TERMS`) are set to zero here. With them, CommonRoad's
  steady yaw rate is 2.7 % (60 km/h) and 6.2 % (90 km/h) above ours, and its lateral velocity
  0.028 and 0.036 m/s above ours.
- Roll kinematics of the slip angles, kept. CommonRoad takes each axle's slip angle from the
  sprung CoG's lateral velocity (``x[10] + a x[5]``) and leaves out the lateral velocity that
  body roll gives the wheel carriers, ``-(h_s - h_ra) x[7]`` (up to 0.12 m/s here, RMS 0.035 and
  0.027 m/s over the transient window). It is CommonRoad's model as published, so the main
  comparison keeps it, and it sets the transient tolerance on lateral velocity;
  :func:`test_transient_matches_with_roll_kinematics` adds the term to a copy of CommonRoad's
  function and the lateral-velocity transient then agrees ten times closer.

Measured (commonroad-vehicle-models 3.0.2, scipy LSODA at rtol 1e-8; our plant at 1 ms).
Steady state is the mean over 3 to 4 s after the steer starts; "RMS" is the RMS difference over
the first 1.5 s, for the yaw rate as a fraction of CommonRoad's steady value, for the lateral
velocity in m/s at the CoG; differences are ours minus CommonRoad's.

==============  =====================  =======  =====================  =========
case            steady yaw rate (1/s)  diff.    steady vy (m/s)        diff.
                CommonRoad / ours               CommonRoad / ours      (m/s)
==============  =====================  =======  =====================  =========
60 km/h, 0.02   0.12743 / 0.12726      -0.13 %  +0.0169 / +0.0160      -0.0009
90 km/h, 0.01   0.09387 / 0.09349      -0.41 %  -0.1398 / -0.1408      -0.0011
==============  =====================  =======  =====================  =========

==============  =============  ==========  ===========================================
case            RMS yaw rate   RMS vy      with roll kinematics: RMS yaw rate, RMS vy
==============  =============  ==========  ===========================================
60 km/h, 0.02   0.77 %         0.028 m/s   0.76 %, 0.0024 m/s
90 km/h, 0.01   0.61 %         0.025 m/s   0.57 %, 0.0020 m/s
==============  =============  ==========  ===========================================

Steady roll: CommonRoad 0.0335 and 0.0371 rad, ours 0.0332 and 0.0366 rad (1 to 1.3 % less).
``python benchmarks/crosscheck_commonroad.py --extra`` prints these tables, the stock-tyre one
and two more cases (at 0.47 g the yaw rate differs by 1.7 %, the lateral velocity by 0.008 m/s:
the load-sensitivity difference grows with the load transfer).

Tolerances and why:

- Steady state: yaw rate within 1 %, lateral velocity within 0.003 m/s. The known difference is
  the tyre load-sensitivity law: CommonRoad's cornering stiffness is linear in the load, so its
  axle stiffness does not change under lateral load transfer; ours is concave (the preset makes
  the two equal at the static loads), and at 0.22 and 0.24 g our front axle loses 0.9 and 1.1 %
  of it, our rear 0.53 and 0.65 %. A bicycle model with those losses predicts -0.19 % and
  -0.51 % yaw rate and -0.0009 and -0.0011 m/s lateral velocity, against -0.13 % and -0.41 %
  and -0.0009 and -0.0011 m/s measured: that is the whole steady difference. The tolerances are
  two to three times that, for what else differs but is small in the linear range (CommonRoad's
  lateral compliances and pitch, our Magic Formula's B varying with the load, the static loads
  1 % apart).
- Transient: RMS yaw-rate difference within 2 % of the steady yaw rate, RMS lateral-velocity
  difference within 0.04 m/s; with the roll term in CommonRoad's slip angles, 1.5 % and
  0.005 m/s. The lateral-velocity bound of 0.04 m/s is the size of the omitted roll term
  (RMS 0.035 m/s at 60 km/h) plus the tight bound; the tight bound and both yaw-rate bounds are
  set by what remains: chiefly our tyres' 0.1 m lateral relaxation length, a 4 to 6 ms lag that
  CommonRoad's tyres do not have (with 0.03 m the RMS yaw-rate difference falls to 0.3 %), then
  our quasi-static load transfer (50 ms lag) against CommonRoad's tyre and suspension dynamics.
"""

from __future__ import annotations

import copy
import inspect
import math
from collections.abc import Callable

import numpy as np
import pytest
import vehiclemodels.vehicle_dynamics_mb as mb_module
from scipy.integrate import solve_ivp
from vehiclemodels.init_mb import init_mb
from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb

from vehicle.manoeuvres import RUN_IN_S, Scenario
from vehicle.params import GRAVITY_M_S2, load_vehicle
from vehicle.plant import Plant
from vehicle.simulate import OUTPUT_RATE_HZ, simulate_batch
from vehicle.tyre import cornering_stiffness

#: (speed in km/h, road-wheel angle in rad): about 0.22 g and 0.24 g in steady state.
CASES = ((60.0, 0.02), (90.0, 0.01))
STEER_RATE_RAD_S = 0.4  # CommonRoad's steering-rate limit for this car
RECORD_S = 4.0  # after the steer starts
SETTLE_S = 3.0  # CommonRoad's straight run before the steer (heave and pitch settle)
TRANSIENT_S = 1.5
STEADY_FROM_S = 3.0
SPEED_GAIN_1_S = 5.0  # CommonRoad's speed tracking: acceleration = gain * speed error

STEADY_YAW_RATE_REL = 0.01
STEADY_VY_M_S = 0.003
TRANSIENT_YAW_RATE_REL = 0.02
TRANSIENT_VY_M_S = 0.04
TIGHT_YAW_RATE_REL = 0.015
TIGHT_VY_M_S = 0.005

#: CommonRoad tyre coefficients that act through camber (or, for p_hy1 and p_vy1, through
#: sign(camber)); zero, because our plant has no camber.
CAMBER_TERMS = ("p_hy1", "p_hy3", "p_vy1", "p_vy3", "p_dy3", "r_vy3", "p_dx3")

# CommonRoad state indices (vehicle_dynamics_mb's list, 0-based).
X_VX, X_YAW_RATE, X_ROLL, X_ROLL_RATE, X_VY = 3, 5, 6, 7, 10
X_VY_FRONT, X_VY_REAR = 15, 20


def commonroad_params(camber: bool = False):
    """CommonRoad's BMW 320i set; without its camber terms unless ``camber``."""
    p = parameters_vehicle2()
    if not camber:
        p = copy.deepcopy(p)
        for name in CAMBER_TERMS:
            setattr(p.tire, name, 0.0)
    return p


def mb_with_roll_kinematics() -> Callable | None:
    """A copy of ``vehicle_dynamics_mb`` whose slip angles include the wheel carriers' lateral
    velocity from body roll, or None if this version's source does not read as expected.

    CommonRoad's sprung mass rolls about its CoG and carries the axles at the roll centres,
    ``h_s - h_ra`` below it; in SAE axes a positive roll rate moves them at ``-(h_s - h_ra)
    x[7]`` relative to the CoG. This is the one change.
    """
    src = inspect.getsource(mb_module)
    front, rear = "(x[10] + p.a*x[5] - x[14]*", "(x[10] - p.b*x[5] - x[19]*"
    if src.count(front) != 2 or src.count(rear) != 2:
        return None
    src = src.replace(front, "(x[10] - (p.h_s - p.h_raf)*x[7] + p.a*x[5] - x[14]*")
    src = src.replace(rear, "(x[10] - (p.h_s - p.h_rar)*x[7] - p.b*x[5] - x[19]*")
    namespace: dict = {}
    exec(compile(src, "vehicle_dynamics_mb_roll_kinematics", "exec"), namespace)
    return namespace["vehicle_dynamics_mb"]


def run_commonroad(
    delta_rad: float,
    speed_m_s: Callable[[float], float],
    p,
    dynamics: Callable = vehicle_dynamics_mb,
) -> tuple[np.ndarray, np.ndarray]:
    """Step steer on CommonRoad's model: states at 200 Hz from the start of the steer.

    Parameters
    ----------
    delta_rad : float
        Road-wheel angle held after the ramp (rad).
    speed_m_s : callable
        Speed to track (m/s) against time from the start of the steer (s).
    p : VehicleParameters
        CommonRoad parameter set.
    dynamics : callable
        ``f(x, u, p)``; CommonRoad's ``vehicle_dynamics_mb`` or a variant.

    Returns
    -------
    t : ndarray
        Time from the start of the steer (s), 0 to :data:`RECORD_S`.
    x : ndarray
        States, shape (len(t), 29).
    """

    def rhs(t, x, steer_rate):
        accel = SPEED_GAIN_1_S * (speed_m_s(t) - x[X_VX])
        return dynamics(list(x), [steer_rate, accel], p)

    opts = {"method": "LSODA", "rtol": 1e-8, "atol": 1e-9, "max_step": 0.01}
    x0 = init_mb([0.0, 0.0, 0.0, speed_m_s(-SETTLE_S), 0.0, 0.0, 0.0], p)
    settle = solve_ivp(rhs, (-SETTLE_S, 0.0), x0, args=(0.0,), **opts)
    # The steering rate is piecewise constant: integrate each piece on its own so that the
    # solver never steps across the corner.
    t_ramp = delta_rad / STEER_RATE_RAD_S
    ramp = solve_ivp(rhs, (0.0, t_ramp), settle.y[:, -1], args=(STEER_RATE_RAD_S,),
                     dense_output=True, **opts)
    hold = solve_ivp(rhs, (t_ramp, RECORD_S), ramp.y[:, -1], args=(0.0,), dense_output=True,
                     **opts)
    for sol in (settle, ramp, hold):
        assert sol.success, sol.message
    t = np.arange(int(round(RECORD_S * OUTPUT_RATE_HZ)) + 1) / OUTPUT_RATE_HZ
    on_ramp = t <= t_ramp
    x = np.empty((t.size, len(x0)))
    x[on_ramp] = ramp.sol(t[on_ramp]).T
    x[~on_ramp] = hold.sol(t[~on_ramp]).T
    return t, x


def commonroad_cog_vy(x: np.ndarray, p) -> np.ndarray:
    """Lateral velocity of CommonRoad's whole car at the sprung CoG's x-station (m/s): the
    mass-weighted mean of the sprung and both unsprung masses, the latter moved along the car by
    their yaw terms (``x[15]`` includes ``+a r``, ``x[20]`` includes ``-b r``)."""
    r = x[:, X_YAW_RATE]
    return (p.m_s * x[:, X_VY] + p.m_uf * (x[:, X_VY_FRONT] - p.a * r)
            + p.m_ur * (x[:, X_VY_REAR] + p.b * r)) / p.m


@pytest.fixture(scope="module")
def vp():
    return load_vehicle("bmw_320i")


@pytest.fixture(scope="module")
def plant_runs(vp) -> list[dict[str, np.ndarray]]:
    """Our plant's J-turns for :data:`CASES`, from the start of the steer, at 200 Hz."""
    scenarios = [
        Scenario(manoeuvre="jturn", speed_kmh=kmh, mu=1.0,
                 steering_wheel_angle_deg=math.degrees(delta * vp.steering_ratio),
                 steering_rate_deg_s=math.degrees(STEER_RATE_RAD_S * vp.steering_ratio),
                 duration_s=RUN_IN_S + RECORD_S)
        for kmh, delta in CASES
    ]
    res = simulate_batch(scenarios, vp)
    k0 = int(round(RUN_IN_S * OUTPUT_RATE_HZ))
    runs = []
    for i in range(len(CASES)):
        runs.append({
            "t_full": res.t - RUN_IN_S,
            "vx_full": res.truth["true_vx"][i],
            "t": res.t[k0:] - RUN_IN_S,
            "yaw_rate": res.truth["true_yaw_rate"][i, k0:],
            "vy": res.truth["true_vy"][i, k0:],
            "vy_cog": res.truth["true_vy"][i, k0:],
            "roll": res.truth["true_roll"][i, k0:],
        })
    return runs


def _commonroad_runs(plant_runs, p, dynamics=vehicle_dynamics_mb) -> list[dict]:
    runs = []
    for (_, delta), ours in zip(CASES, plant_runs, strict=True):
        def speed(t, t_ref=ours["t_full"], v_ref=ours["vx_full"]):
            return float(np.interp(t, t_ref, v_ref))

        t, x = run_commonroad(delta, speed, p, dynamics)
        assert np.allclose(t, ours["t"], atol=1e-9)
        runs.append({"t": t, "yaw_rate": x[:, X_YAW_RATE], "vy": x[:, X_VY],
                     "vy_cog": commonroad_cog_vy(x, p), "roll": -x[:, X_ROLL],
                     "vx": x[:, X_VX]})
    return runs


@pytest.fixture(scope="module")
def commonroad_runs(plant_runs) -> list[dict]:
    return _commonroad_runs(plant_runs, commonroad_params())


def compare(ours: dict, theirs: dict) -> dict[str, float]:
    """Steady-state values, their differences and transient RMS differences (ours - theirs)."""
    t = ours["t"]
    steady, transient = t >= STEADY_FROM_S, t <= TRANSIENT_S
    r_o, r_c = ours["yaw_rate"][steady].mean(), theirs["yaw_rate"][steady].mean()
    vy_o, vy_c = ours["vy"][steady].mean(), theirs["vy"][steady].mean()

    def rms(a: np.ndarray) -> float:
        return float(np.sqrt(np.mean(a[transient] ** 2)))

    return {
        "yaw_rate_ours": r_o, "yaw_rate_commonroad": r_c, "yaw_rate_rel": r_o / r_c - 1.0,
        "vy_ours": vy_o, "vy_commonroad": vy_c, "vy_diff": vy_o - vy_c,
        "rms_yaw_rate_rel": rms(ours["yaw_rate"] - theirs["yaw_rate"]) / abs(r_c),
        "rms_vy": rms(ours["vy_cog"] - theirs["vy_cog"]),
        "ay_g": r_c * theirs["vx"][steady].mean() / GRAVITY_M_S2,
    }


def test_preset_has_commonroads_axle_cornering_stiffness(vp):
    """Our static axle cornering stiffness equals CommonRoad's (|K_y| = -p_ky1 Fz, linear) at
    its own static axle loads, front and rear, as the preset's fit claims."""
    p = commonroad_params()
    g, L = GRAVITY_M_S2, p.a + p.b
    theirs = -p.tire.p_ky1 * np.array([p.m_s * g * p.b / L + p.m_uf * g,
                                       p.m_s * g * p.a / L + p.m_ur * g])
    k = cornering_stiffness(Plant(vp).fz_static, vp.tyre)
    ours = np.array([k[:2].sum(), k[2:].sum()])
    np.testing.assert_allclose(ours, theirs, rtol=1e-7)
    # The rest of the mapping: the same car where the two models' parameters meet directly.
    assert (vp.mass_kg, vp.sprung_mass_kg, vp.yaw_inertia_kgm2) == (p.m, p.m_s, p.I_z)
    assert (vp.cog_to_front_axle_m, vp.cog_to_rear_axle_m) == (p.a, p.b)
    assert (vp.track_front_m, vp.track_rear_m, vp.wheel_radius_m) == (p.T_f, p.T_r, p.R_w)


@pytest.mark.parametrize("case", range(len(CASES)), ids=[f"{k:g}kmh" for k, _ in CASES])
def test_steady_state_step_steer_matches_commonroad(plant_runs, commonroad_runs, case):
    """Steady yaw rate within 1 %, lateral velocity within 0.003 m/s (see the module notes)."""
    c = compare(plant_runs[case], commonroad_runs[case])
    assert c["ay_g"] < 0.3, "not the linear range any more"
    assert abs(c["yaw_rate_rel"]) < STEADY_YAW_RATE_REL, c
    assert abs(c["vy_diff"]) < STEADY_VY_M_S, c
    # Same speed in both (CommonRoad tracks ours), or the comparison would mean nothing.
    steady = plant_runs[case]["t"] >= STEADY_FROM_S
    assert np.max(np.abs(commonroad_runs[case]["vx"] - np.interp(
        commonroad_runs[case]["t"], plant_runs[case]["t_full"], plant_runs[case]["vx_full"]
    ))[steady]) < 0.02


@pytest.mark.parametrize("case", range(len(CASES)), ids=[f"{k:g}kmh" for k, _ in CASES])
def test_transient_step_steer_matches_commonroad(plant_runs, commonroad_runs, case):
    """RMS differences over the first 1.5 s: yaw rate within 2 % of its steady value, lateral
    velocity at the CoG within 0.04 m/s; roll the same sign and within 5 % in steady state."""
    ours, theirs = plant_runs[case], commonroad_runs[case]
    c = compare(ours, theirs)
    assert c["rms_yaw_rate_rel"] < TRANSIENT_YAW_RATE_REL, c
    assert c["rms_vy"] < TRANSIENT_VY_M_S, c
    steady = ours["t"] >= STEADY_FROM_S
    roll_o, roll_c = ours["roll"][steady].mean(), theirs["roll"][steady].mean()
    assert roll_o > 0 and abs(roll_o / roll_c - 1.0) < 0.05, (roll_o, roll_c)


def test_transient_matches_with_roll_kinematics(plant_runs):
    """With the wheel carriers' roll velocity in CommonRoad's slip angles (the one kinematic
    term its model leaves out), the transient agrees to 1.5 % (yaw rate) and 0.005 m/s (vy)."""
    dynamics = mb_with_roll_kinematics()
    if dynamics is None:
        pytest.skip("vehicle_dynamics_mb's source differs from the version this patch reads")
    for case, theirs in enumerate(_commonroad_runs(plant_runs, commonroad_params(), dynamics)):
        c = compare(plant_runs[case], theirs)
        assert c["rms_yaw_rate_rel"] < TIGHT_YAW_RATE_REL, (CASES[case], c)
        assert c["rms_vy"] < TIGHT_VY_M_S, (CASES[case], c)
        assert abs(c["yaw_rate_rel"]) < STEADY_YAW_RATE_REL, (CASES[case], c)
