"""Estimator identity (what the study's cache key hashes beyond the parameters)."""

import dataclasses

import estimators
import estimators.gaussian as gaussian
from estimators.noise import load_noise


def test_default_tuning_file_is_part_of_the_identity(monkeypatch):
    """A filter left at its shipped tuning (noise=None) must change identity when that file
    does: the cached estimates of the reference study otherwise outlive a retune."""
    before = estimators.make("linear_kf").identity()
    shipped = load_noise("linear_kf")
    edited = dataclasses.replace(shipped, process_vy_m2_s3=shipped.process_vy_m2_s3 * 10)

    def fake(name):
        return edited if name == "linear_kf" else load_noise(name)

    monkeypatch.setattr(gaussian, "load_noise", fake)
    after = estimators.make("linear_kf").identity()
    assert before != after
    assert before["vehicle"] == after["vehicle"]


def test_hybrid_identity_follows_its_physics_estimator(monkeypatch):
    before = estimators.make("hybrid_ekf").identity()
    assert {"hybrid_ekf.json", "hybrid_ekf.safetensors", "physics"} <= set(before)
    shipped = load_noise("ekf")
    edited = dataclasses.replace(shipped, process_vy_m2_s3=shipped.process_vy_m2_s3 * 10)
    monkeypatch.setattr(gaussian, "load_noise",
                        lambda name: edited if name == "ekf" else load_noise(name))
    assert estimators.make("hybrid_ekf").identity() != before
