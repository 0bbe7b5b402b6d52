import math

import numpy as np
import pytest

from estimators import NotResetError, clone
from estimators.kinematic import KinematicIntegrator
from estimators.testing import synthetic_stream


def test_step_before_reset_is_a_clear_error():
    with pytest.raises(NotResetError, match="reset"):
        KinematicIntegrator().step({"t": 0.0, "ay": 0.0, "yaw_rate": 0.0, "vx": 1.0})


def test_step_rejects_non_increasing_time():
    est = KinematicIntegrator().reset()
    est.step({"t": 1.0, "ay": 0.0, "yaw_rate": 0.0, "vx": 1.0})
    with pytest.raises(ValueError, match="strictly increasing"):
        est.step({"t": 1.0, "ay": 0.0, "yaw_rate": 0.0, "vx": 1.0})


def test_run_rejects_several_runs(nominal):
    stream = nominal.assign(run_id=np.arange(len(nominal)) % 2)
    with pytest.raises(ValueError, match="several runs"):
        KinematicIntegrator().run(stream)


def test_run_rejects_empty_and_names_missing_channel(nominal):
    with pytest.raises(ValueError, match="empty"):
        KinematicIntegrator().run(nominal.iloc[:0])
    with pytest.raises(ValueError, match="yaw_rate"):
        KinematicIntegrator().run(nominal.drop(columns=["yaw_rate"]))


def test_unknown_column_error_names_it(nominal):
    with pytest.raises(ValueError, match="speed_kmh"):
        KinematicIntegrator().run(nominal.assign(speed_kmh=50.0))


def test_step_ignores_non_numeric_and_clone_is_fresh():
    est = KinematicIntegrator(vy_initial=0.2).reset()
    out = est.step({"t": 0.0, "ay": "garbage", "yaw_rate": None, "vx": math.inf})
    assert out == {"vy": 0.2}
    twin = clone(est)
    assert twin.get_params() == {"vy_initial": 0.2} and not hasattr(twin, "vy_")


def test_kinematic_integrates_an_offset_into_linear_drift():
    # A constant 0.1 m/s^2 ay offset at zero yaw rate drifts vy by 0.1 t.
    stream = synthetic_stream(duration_s=4.0, steer_amplitude_rad=0.0)
    stream = stream.assign(ay=0.1, yaw_rate=0.0)
    out = KinematicIntegrator().run(stream)
    t = out["t"].to_numpy()
    np.testing.assert_allclose(out["vy"].to_numpy(), 0.1 * t, rtol=0, atol=1e-12)


def test_kinematic_tracks_truth_without_offsets(nominal):
    out = KinematicIntegrator().run(nominal)
    err = out["vy"].to_numpy() - nominal["true_vy"].to_numpy()
    # Sensor noise (0.05 m/s^2 on ay) integrates as a random walk: ~0.05*sqrt(dt*T) = 0.006 m/s
    # after 3 s, plus the one-sample lag of the zero-order hold; 0.05 m/s is 8 sigma of that.
    assert np.sqrt(np.mean(err**2)) < 0.05


@pytest.mark.parametrize(
    ("sample", "exc", "text"),
    [
        ([0.0, 1.0], TypeError, "KinematicIntegrator.step: sample must be a mapping"),
        ({"ay": 0.0}, ValueError, "KinematicIntegrator.step: sample lacks the time stamp 't'"),
        ({"t": None}, ValueError, "'t' must be a finite number [s], got None"),
        ({"t": "x"}, ValueError, "'t' must be a finite number [s], got 'x'"),
    ],
)
def test_step_on_a_bad_sample_is_a_one_line_error(sample, exc, text):
    est = KinematicIntegrator().reset()
    with pytest.raises(exc) as info:
        est.step(sample)
    assert text in str(info.value) and "\n" not in str(info.value)
    assert not isinstance(info.value, KeyError)


def test_optional_hooks_have_defaults():
    est = KinematicIntegrator().reset()
    assert est.info() == {}
    assert est.identity() == {}
    assert est.parameter_count() is None
    assert est.diagnostics() == {}


def test_diagnostics_report_nis_where_tagged(nominal):
    from estimators.ekf import EKF

    est = EKF().reset()
    rec = nominal.iloc[0].to_dict()
    est.step(rec)
    est.step({**rec, "t": rec["t"] + 0.005})
    diag = est.diagnostics()
    assert diag == {"nis": est.nis_, "nis_dof": 3.0} and diag["nis"] >= 0


def test_tags_refuse_a_negative_tolerance():
    from estimators import Tags

    with pytest.raises(ValueError, match="run_matches_step_atol"):
        Tags(run_matches_step_atol=-1.0)


def test_a_string_column_is_refused_naming_it():
    """Issue 21: a string column raised pandas' message without the column's name."""
    from estimators.kinematic import KinematicIntegrator
    from estimators.testing import synthetic_stream

    stream = synthetic_stream(duration_s=0.5)[["t", "ay", "yaw_rate", "vx"]]
    stream["ay"] = stream["ay"].map(lambda v: f"{v:.3f}")
    with pytest.raises(TypeError, match="stream column 'ay': expected numbers in SI units, "
                                        "got dtype"):
        KinematicIntegrator().run(stream)
