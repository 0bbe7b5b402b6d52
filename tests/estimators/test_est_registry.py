import subprocess
import sys

import pytest

import estimators
from estimators import UnknownEstimatorError, UnknownParameterError
from estimators.registry import GROUP, LEGACY_GROUP


def _declared() -> set[str]:
    import tomllib
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "pyproject.toml").read_text()
    return set(tomllib.loads(text)["project"]["entry-points"]["lateral_velocity.estimators"])


#: Every estimator this distribution registers: the entry points pyproject.toml declares.
OURS = _declared()


def test_ours_are_registered_and_recognised_as_ours():
    assert {"kinematic", "ekf", "ukf", "linear_kf", "lstm"} <= OURS
    assert set(estimators.available()) >= OURS
    assert set(estimators.ours()) == OURS
    assert not set(estimators.plugins()) & OURS
    assert set(estimators.ours()) | set(estimators.plugins()) == set(estimators.available())


def test_make_builds_with_params():
    est = estimators.make("kinematic", vy_initial=0.5)
    assert est.get_params() == {"vy_initial": 0.5}


def test_unknown_name_lists_known_ones():
    with pytest.raises(UnknownEstimatorError) as info:
        estimators.make("no_such_estimator")
    msg = str(info.value)
    assert "no_such_estimator" in msg
    for name in estimators.available():
        assert name in msg


def test_unknown_keyword_lists_the_known_parameters():
    with pytest.raises(UnknownParameterError) as info:
        estimators.make("kinematic", vy_init=0.5)
    assert str(info.value) == ("kinematic: unknown parameter(s) vy_init; known parameters: "
                               "vy_initial")
    assert isinstance(info.value, TypeError)
    from estimators.kinematic import KinematicIntegrator
    from estimators.registry import check_keywords

    check_keywords(KinematicIntegrator, {"vy_initial": 1.0})
    with pytest.raises(UnknownParameterError, match="^KinematicIntegrator: unknown parameter"):
        check_keywords(KinematicIntegrator, {"gain": 1.0})


def test_both_groups_are_read_and_the_namespaced_one_wins(monkeypatch):
    from importlib.metadata import EntryPoint

    import estimators.registry as registry

    legacy = [EntryPoint("old_only", "estimators.kinematic:KinematicIntegrator", LEGACY_GROUP),
              EntryPoint("both", "estimators.ekf:EKF", LEGACY_GROUP)]
    current = [EntryPoint("both", "estimators.kinematic:KinematicIntegrator", GROUP)]
    monkeypatch.setattr(registry, "entry_points",
                        lambda group: {LEGACY_GROUP: legacy, GROUP: current}[group])
    assert registry.available() == ["both", "old_only"]
    assert registry.get_class("both").__name__ == "KinematicIntegrator"
    assert registry.get_class("old_only").__name__ == "KinematicIntegrator"


def test_listing_imports_nothing_heavy():
    code = (
        "import sys, estimators; names = estimators.available(); "
        "heavy = [m for m in ('torch', 'casadi', 'filterpy', 'control') if m in sys.modules]; "
        "print(heavy); assert not heavy, heavy; assert names"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
