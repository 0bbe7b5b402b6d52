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


def _by(ep, dist_name):
    from types import SimpleNamespace

    return ep._for(SimpleNamespace(metadata={"Name": dist_name}))


def test_a_name_registered_by_two_plugins_is_an_error_naming_both(monkeypatch):
    from importlib.metadata import EntryPoint

    import estimators.registry as registry

    current = [_by(EntryPoint("dup", "plug_a.est:A", GROUP), "plug-a"),
               _by(EntryPoint("dup", "plug_b.est:B", GROUP), "plug-b"),
               _by(EntryPoint("solo", "estimators.kinematic:KinematicIntegrator", GROUP), "c")]
    monkeypatch.setattr(registry, "entry_points",
                        lambda group: {LEGACY_GROUP: [], GROUP: current}[group])
    assert registry.available() == ["dup", "solo"]
    with pytest.raises(estimators.EstimatorNameClashError) as info:
        registry.get_class("dup")
    msg = str(info.value)
    for part in ("'dup'", "plug_a.est:A", "plug-a", "plug_b.est:B", "plug-b"):
        assert part in msg
    assert registry.get_class("solo").__name__ == "KinematicIntegrator"  # others still work


def test_one_name_in_both_groups_by_two_distributions_is_a_clash(monkeypatch):
    from importlib.metadata import EntryPoint

    import estimators.registry as registry

    legacy = [_by(EntryPoint("dup", "old_pkg:Old", LEGACY_GROUP), "old-pkg")]
    moved = [_by(EntryPoint("moved", "pkg:New", LEGACY_GROUP), "pkg")]
    current = [_by(EntryPoint("dup", "new_pkg:New", GROUP), "new-pkg"),
               _by(EntryPoint("moved", "pkg:Newer", GROUP), "pkg")]
    monkeypatch.setattr(registry, "entry_points",
                        lambda group: {LEGACY_GROUP: legacy + moved, GROUP: current}[group])
    with pytest.raises(estimators.EstimatorNameClashError, match="old_pkg:Old.*new_pkg:New"):
        registry.get_class("dup")
    # One distribution in both groups is a package moving to the namespaced group: no clash.
    assert registry._scan()[1].keys() == {"dup"}
