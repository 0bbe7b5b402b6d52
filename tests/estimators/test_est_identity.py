"""Estimator identity (what the study's cache key hashes beyond the parameters)."""

import dataclasses
import hashlib

import estimators
import estimators.gaussian as gaussian
from estimators.noise import load_noise
from estimators.params import load_single_track, vehicle_file
from estimators.validation import FileParameter, Interval, Nullable
from vehicle.config import to_mapping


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
    # The declared checkpoint file (its two files' hashes) and the physics estimator's own.
    assert set(before) == {"checkpoint", "physics"}
    assert set(before["checkpoint"]) == {"hybrid_ekf.json", "hybrid_ekf.safetensors"}
    shipped = load_noise("ekf")
    edited = dataclasses.replace(shipped, process_vy_m2_s3=shipped.process_vy_m2_s3 * 10)
    monkeypatch.setattr(gaussian, "load_noise",
                        lambda name: edited if name == "ekf" else load_noise(name))
    assert estimators.make("hybrid_ekf").identity() != before


class _TwoFiles(estimators.Estimator):
    """A plug-in declaring two files under names the study knows nothing of."""

    _parameter_constraints = {
        "car": vehicle_file(),
        "weights": Nullable(FileParameter("checkpoint")),
        "gain": Interval(0, None),
    }

    def __init__(self, car="sedan_d", weights=None, gain=1.0) -> None:
        self.car = car
        self.weights = weights
        self.gain = gain


def test_the_default_identity_holds_every_declared_file_by_its_declaration(tmp_path):
    assert {k: d.kind for k, d in _TwoFiles.file_parameters().items()} == {
        "car": "vehicle", "weights": "checkpoint"}
    blob = tmp_path / "w.bin"
    blob.write_bytes(b"abc")
    ident = _TwoFiles(weights=str(blob)).identity()
    # The vehicle file as its loaded, validated set; a file without a loader by its bytes.
    assert ident["car"] == to_mapping(load_single_track("sedan_d"))
    assert ident["weights"] == {"w.bin": hashlib.sha256(b"abc").hexdigest()}
    assert "weights" not in _TwoFiles().identity()  # None names no file
    # A loaded object is its own contents.
    assert _TwoFiles(car=load_single_track("sedan_d")).identity()["car"] == ident["car"]
