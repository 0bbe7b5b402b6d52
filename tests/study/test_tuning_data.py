"""The filters' tuning data (study.tuning_data): a fixed, spanning subset of the training grid."""

from study.tuning_data import N_RUNS, tuning_scenarios
from vehicle.grids import TRAIN_ANGLES_DEG, TRAIN_MU, grid


def test_subset_is_fixed_and_spans_the_grid():
    a, b = tuning_scenarios(), tuning_scenarios()
    assert a == b and len(a) == N_RUNS
    train = grid("train")
    assert all(s in train for s in a)
    assert {s.mu for s in a} == set(TRAIN_MU)
    assert {s.steering_wheel_angle_deg for s in a} == set(TRAIN_ANGLES_DEG)
    assert {s.direction for s in a} == {"left", "right"}
