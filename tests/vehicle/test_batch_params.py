"""One batch, many kinds of run: manoeuvres of every program family, flat and tilted roads,
split and stepped friction, the cars of the fleet (front- and rear-driven, one with a tyre
per axle) and perturbed variants. A run's record must not depend on the batch it is
integrated in (that is what lets a campaign pack its records into few large batches): bit
for bit the record it gets alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vehicle.batch_params import batch_key, check_batch, per_run
from vehicle.manoeuvres import Scenario
from vehicle.params import GRAVITY_M_S2, load_vehicle
from vehicle.perturb import Perturbation, perturb
from vehicle.plant import Plant
from vehicle.road import Road
from vehicle.simulate import DEFAULT_DT_S, OUTPUT_RATE_HZ, simulate, simulate_batch

VP = load_vehicle("sedan_d")
HEAVY = perturb(VP, Perturbation(payload_kg=300.0, payload_x_m=-0.8,
                                 cornering_stiffness_scale=0.8))
WORN = perturb(VP, Perturbation(payload_kg=80.0, payload_x_m=0.5, friction_scale=0.85,
                                cornering_stiffness_scale=1.2))
SUV = load_vehicle("suv")  # rear-driven, another engine map and final drive
SPORTS = load_vehicle("sports_rwd")  # a tyre per axle: the whole batch evaluates per axle
CITY = perturb(load_vehicle("city_car"), Perturbation(payload_kg=150.0, payload_x_m=-0.3))

# (scenario, truth vehicle): every program family, every road feature, three variants.
RUNS = [
    (Scenario(manoeuvre="jturn", speed_kmh=60.0, mu=0.5, steering_wheel_angle_deg=90.0,
              duration_s=3.5, seed=1), VP),
    (Scenario(manoeuvre="sine", speed_kmh=80.0, mu=1.0, steering_wheel_angle_deg=60.0,
              duration_s=3.5, seed=2, road=Road(bank_deg=3.0)), HEAVY),
    (Scenario(manoeuvre="dlc", speed_kmh=70.0, mu=1.0, duration_s=3.5, seed=3), WORN),
    (Scenario(manoeuvre="dlc", speed_kmh=50.0, mu=0.85, duration_s=3.0, seed=4), VP),
    (Scenario(manoeuvre="circle", speed_kmh=40.0, mu=1.0, radius_m=40.0, duration_s=3.5,
              seed=5, road=Road(grade_deg=-3.0)), HEAVY),
    (Scenario(manoeuvre="launch", speed_kmh=40.0, mu=1.0, duration_s=3.5, seed=6,
              road=Road(grade_deg=4.0)), WORN),
    (Scenario(manoeuvre="reverse", speed_kmh=6.0, mu=1.0, steering_wheel_angle_deg=200.0,
              duration_s=3.5, seed=7), HEAVY),
    (Scenario(manoeuvre="slalom", speed_kmh=60.0, mu=1.0, steering_wheel_angle_deg=40.0,
              duration_s=3.0, seed=8, road=Road(mu_right=0.3)), VP),
    (Scenario(manoeuvre="random_steer", speed_kmh=50.0, mu=1.0, steering_wheel_angle_deg=50.0,
              duration_s=3.5, seed=9, road=Road(mu_step_to=0.4, mu_step_at_s=2.5)), WORN),
    (Scenario(manoeuvre="dlc", speed_kmh=60.0, mu=1.0, duration_s=3.5, seed=10), SUV),
    (Scenario(manoeuvre="sine_dwell", speed_kmh=80.0, mu=1.0, steering_wheel_angle_deg=80.0,
              duration_s=3.5, seed=11, road=Road(bank_deg=-2.0)), SPORTS),
    (Scenario(manoeuvre="launch", speed_kmh=30.0, mu=0.85, duration_s=3.5, seed=12), CITY),
    (Scenario(manoeuvre="stop_and_go", speed_kmh=30.0, mu=1.0, duration_s=3.5, seed=13), SUV),
]


def _alone_and_together(runs):
    scenarios = [s for s, _ in runs]
    together = simulate_batch(scenarios, [v for _, v in runs])
    alone = [simulate_batch([s], v) for s, v in runs]
    return together, alone


@pytest.mark.slow
def test_a_run_gets_the_same_bits_in_a_mixed_batch_as_alone():
    together, alone = _alone_and_together(RUNS)
    every = round(1.0 / (OUTPUT_RATE_HZ * DEFAULT_DT_S))
    for i, ((s, _), one) in enumerate(zip(RUNS, alone, strict=True)):
        n_out = one.t.size
        n_ideal = (n_out - 1) * every + 1
        for table in ("truth", "diagnostics"):
            for name, col in getattr(one, table).items():
                got = getattr(together, table)[name][i, :n_out]
                assert got.tobytes() == col[0].tobytes(), (s.manoeuvre, table, name)
        for name, col in one.ideal.items():
            assert together.ideal[name][i, :n_ideal].tobytes() == col[0, :n_ideal].tobytes(), \
                (s.manoeuvre, "ideal", name)
        assert together.metadata["cone_hits"][i] == one.metadata["cone_hits"][0]
    # The variants really differ: the heavy, soft-tyred car's sine on the bank is not the
    # nominal car's (a batch that silently shared parameters would pass the check above only
    # if every run were nominal).
    nominal = simulate_batch([RUNS[1][0]], VP)
    assert not np.array_equal(nominal.truth["true_vy"], alone[1].truth["true_vy"])


def test_simulate_packs_a_cars_variants_manoeuvres_and_roads_into_one_batch(monkeypatch):
    import vehicle.simulate as sim

    sizes = []
    real = sim.simulate_batch

    def spy(scenarios, vehicle, dt=DEFAULT_DT_S):
        sizes.append(len(scenarios))
        return real(scenarios, vehicle, dt)

    monkeypatch.setattr(sim, "simulate_batch", spy)
    runs = [(dataclasses.replace(s, duration_s=2.5), v) for s, v in RUNS[:6]]
    ds = simulate([s for s, _ in runs], vehicle=[v for _, v in runs], workers=1)
    assert sizes == [len(runs)]
    assert ds.runs["run_id"].tolist() == list(range(len(runs)))
    # Other cars share the batch; a car that differs in what a batch shares (here its
    # steering geometry) starts another; the runs keep their order in the dataset.
    sizes.clear()
    ackermann = dataclasses.replace(SUV, ackermann_fraction=0.5)
    cars = [(SUV, SPORTS, ackermann)[i % 3] for i in range(len(runs))]
    ds = simulate([s for s, _ in runs], vehicle=cars, workers=1)
    assert sorted(sizes) == [2, 4]
    assert ds.runs["manoeuvre"].tolist() == [s.manoeuvre for s, _ in runs]


def test_the_fleet_and_its_variants_share_a_batch_key():
    fleet = [load_vehicle(n) for n in ("sedan_d", "suv", "hatchback", "city_car", "sports_rwd")]
    assert len({batch_key(v) for v in [*fleet, HEAVY, WORN, CITY]}) == 1
    check_batch([*fleet, HEAVY, WORN])


def test_a_set_that_differs_in_a_shared_parameter_is_refused_naming_it():
    steered = dataclasses.replace(VP, ackermann_fraction=0.5)
    with pytest.raises(ValueError, match=r"vehicle\[1\]\.ackermann_fraction: runs of one batch"):
        Plant([VP, steered])
    gearbox = dataclasses.replace(VP, powertrain=dataclasses.replace(
        VP.powertrain, gear_ratios=tuple(1.1 * g for g in VP.powertrain.gear_ratios)))
    assert batch_key(gearbox) != batch_key(VP)
    with pytest.raises(ValueError, match=r"vehicle\[2\]\.powertrain"):
        check_batch([VP, HEAVY, gearbox])


def test_per_run_parameters_are_shared_values_when_all_runs_agree():
    assert per_run([1.5, 1.5, 1.5]) == 1.5
    np.testing.assert_array_equal(per_run([1.0, 2.0]), [1.0, 2.0])
    assert per_run([1.0, 2.0], column=True).shape == (2, 1)
    plant = Plant([VP, VP])
    assert isinstance(plant.mass_kg, float) and plant.mass_kg == VP.mass_kg
    mixed = Plant([VP, HEAVY])
    np.testing.assert_array_equal(mixed.mass_kg, [VP.mass_kg, HEAVY.mass_kg])
    assert mixed.wheel_x.shape == (2, 4)
    # Static loads: each run's own, summing to its own weight.
    np.testing.assert_allclose(mixed.fz_static.sum(axis=1),
                               np.array([VP.mass_kg, HEAVY.mass_kg]) * GRAVITY_M_S2)
