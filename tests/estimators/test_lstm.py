"""The LSTM estimators: network, checkpoints, streaming inference (torch-marked)."""

import hashlib
import json
import math
import pickle
import shutil

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from estimators.lstm.checkpoint import (  # noqa: E402
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from estimators.lstm.estimator import LSTMEstimator  # noqa: E402
from estimators.lstm.inference import NumpyLSTM  # noqa: E402
from estimators.lstm.network import LateralVelocityLSTM, parameter_count  # noqa: E402
from estimators.lstm.windows import Normalization  # noqa: E402
from estimators.testing import check_estimator, synthetic_stream  # noqa: E402
from vehicle.channels import SENSOR_NAMES  # noqa: E402

pytestmark = pytest.mark.torch



@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    # Other jobs share this machine's two cores; more torch threads only fight over them.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# --- fixtures ------------------------------------------------------------------------------------
def _random_checkpoint(folder, seq_len=3, hidden=32, channels=SENSOR_NAMES, seed=0):
    """An untrained (seeded) network with a plausible normalization, saved as a checkpoint."""
    torch.manual_seed(seed)
    net = LateralVelocityLSTM(len(channels), hidden, 16)
    x = synthetic_stream(duration_s=4.0, seed=9)[list(channels)].to_numpy()
    norm = Normalization.fit(x, channels)
    meta = {"channels": list(channels), "seq_len": seq_len, "hidden_size": hidden,
            "dense_size": 16, "normalization": norm.to_json(), "dataset": {"hash": "none"}}
    return net.to_numpy(), save_checkpoint(folder / "rand", net.to_numpy(), meta)


@pytest.fixture(scope="module")
def tiny_trained(tmp_path_factory):
    """(weights, checkpoint path) of a seeded, untrained seq_len 3 network."""
    return _random_checkpoint(tmp_path_factory.mktemp("ckpt"))


def _stream(seconds=3.0, seed=0):
    return synthetic_stream(duration_s=seconds, seed=seed)


# --- network -------------------------------------------------------------------------------------
def test_parameter_count_is_the_references_with_one_bias_per_gate():
    net = LateralVelocityLSTM(12, 128, 64)
    assert parameter_count(net) == 80_513
    # nn.LSTM's own count (two bias vectors per gate) would be 81,025
    assert sum(p.numel() for p in net.parameters()) == 81_025
    assert not net.lstm.bias_hh_l0.requires_grad
    assert sum(w.size for w in net.to_numpy().values()) == 80_513


def test_only_one_bias_vector_trains():
    net = LateralVelocityLSTM(12, 16, 8)
    opt = torch.optim.Adam(net.trainable_parameters(), lr=1e-2)
    bias_before = net.lstm.bias_ih_l0.detach().clone()
    for _ in range(3):
        opt.zero_grad()
        loss = (net(torch.randn(4, 5, 12)) - 1.0).pow(2).mean()
        loss.backward()
        opt.step()
    assert torch.all(net.lstm.bias_hh_l0 == 0)
    assert not torch.equal(net.lstm.bias_ih_l0, bias_before)


def test_numpy_inference_equals_torch():
    torch.manual_seed(0)
    net = LateralVelocityLSTM(12, 32, 16)
    w = net.to_numpy()
    x = np.random.default_rng(0).standard_normal((50, 5, 12))
    with torch.no_grad():
        ref64 = LateralVelocityLSTM.from_numpy(w).double()(torch.from_numpy(x)).numpy()
        ref32 = net(torch.from_numpy(x.astype(np.float32))).numpy()
    got = NumpyLSTM(w)(x)
    assert np.max(np.abs(got - ref64)) < 1e-12
    assert np.max(np.abs(got - ref32)) < 1e-5


# --- checkpoints ---------------------------------------------------------------------------------
def test_save_load_round_trip_gives_identical_outputs(tiny_trained):
    weights, path = tiny_trained
    ckpt = load_checkpoint(path)
    for k, v in weights.items():
        assert np.array_equal(ckpt.weights[k], v)
    assert ckpt.seq_len == 3 and ckpt.channels == SENSOR_NAMES
    assert ckpt.metadata["dataset"]["hash"] == "none"
    stream = _stream()
    a = LSTMEstimator(checkpoint=path).run(stream)
    b = LSTMEstimator(checkpoint=str(path.with_suffix(".json"))).run(stream)
    assert np.array_equal(a["vy"].to_numpy(), b["vy"].to_numpy())
    # and a reloaded copy written again gives the same bytes
    again = save_checkpoint(path.parent / "again", ckpt.weights, {
        k: v for k, v in ckpt.metadata.items() if not k.startswith(("format", "weights_"))})
    assert again.read_bytes() == path.read_bytes()


@pytest.fixture()
def ckpt_copy(tiny_trained, tmp_path):
    _, path = tiny_trained
    for suffix in (".safetensors", ".json"):
        shutil.copy(path.with_suffix(suffix), tmp_path / f"m{suffix}")
    return tmp_path / "m"


def test_corrupted_weights_are_refused(ckpt_copy):
    w = ckpt_copy.with_suffix(".safetensors")
    raw = bytearray(w.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    w.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_checkpoint(ckpt_copy)
    w.write_bytes(bytes(raw[:100]))  # truncated
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_checkpoint(ckpt_copy)


def test_corrupted_or_foreign_metadata_is_refused(ckpt_copy):
    meta = ckpt_copy.with_suffix(".json")
    good = meta.read_text()
    meta.write_text(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match="not JSON"):
        load_checkpoint(ckpt_copy)
    meta.write_text(json.dumps({"some": "other tool's file"}))
    with pytest.raises(CheckpointError, match="not an LSTM checkpoint"):
        load_checkpoint(ckpt_copy)
    d = json.loads(good)
    d["format_version"] = 99
    meta.write_text(json.dumps(d))
    with pytest.raises(CheckpointError, match="version"):
        load_checkpoint(ckpt_copy)
    meta.unlink()
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(ckpt_copy)


def test_foreign_unsigned_safetensors_is_refused(ckpt_copy):
    from safetensors.numpy import save_file

    w = ckpt_copy.with_suffix(".safetensors")
    save_file({"lstm.weight_ih": np.zeros((512, 12), np.float32)}, str(w))
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_checkpoint(ckpt_copy)
    # Even with metadata "signed" for it (sha matches), wrong tensors are named.
    meta = ckpt_copy.with_suffix(".json")
    d = json.loads(meta.read_text())
    d["weights_sha256"] = hashlib.sha256(w.read_bytes()).hexdigest()
    meta.write_text(json.dumps(d))
    with pytest.raises(CheckpointError, match="expected"):
        load_checkpoint(ckpt_copy)


class _Payload:
    """Unpickling this runs code: it creates the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_code_payload_is_never_executed(ckpt_copy, tmp_path):
    marker = tmp_path / "pwned"
    blob = pickle.dumps({"state_dict": _Payload(marker)})
    assert not marker.exists()
    pt = tmp_path / "evil.pt"
    torch.save({"x": _Payload(marker)}, pt)
    with pytest.raises(CheckpointError, match="pickle"):
        load_checkpoint(pt)
    # A pickle disguised as the weights file, with metadata claiming its hash.
    w = ckpt_copy.with_suffix(".safetensors")
    w.write_bytes(blob)
    meta = ckpt_copy.with_suffix(".json")
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_checkpoint(ckpt_copy)
    d = json.loads(meta.read_text())
    d["weights_sha256"] = hashlib.sha256(blob).hexdigest()
    meta.write_text(json.dumps(d))
    with pytest.raises(CheckpointError, match="safetensors"):
        load_checkpoint(ckpt_copy)
    with pytest.raises(CheckpointError):
        LSTMEstimator(checkpoint=ckpt_copy).reset()
    assert not marker.exists()


# --- the estimator -------------------------------------------------------------------------------
@pytest.mark.parametrize("stateful", [False, True])
def test_step_equals_run_and_conforms(tiny_trained, stateful):
    _, path = tiny_trained
    est = LSTMEstimator(checkpoint=path, stateful=stateful)
    check_estimator(est)
    stream = _stream(seconds=2.0, seed=4)
    ran = est.run(stream)["vy"].to_numpy()
    est.reset()
    looped = np.array([est.step(r)["vy"] for r in stream.to_dict("records")])
    assert np.max(np.abs(ran - looped)) < 1e-9
    # step() continues a stream after run() as the step loop would
    est.run(stream.iloc[:150])
    cont = [est.step(r)["vy"] for r in stream.iloc[150:].to_dict("records")]
    assert np.max(np.abs(np.array(cont) - ran[150:])) < 1e-9


def test_before_the_window_is_full_it_is_padded_with_the_first_sample(tiny_trained):
    _, path = tiny_trained
    est = LSTMEstimator(checkpoint=path, max_sideslip_deg=None)
    stream = _stream(seconds=0.1)
    out = est.run(stream)["vy"].to_numpy()
    model = est.model_
    zn = (stream[list(SENSOR_NAMES)].to_numpy() - model.mean) / model.std
    first = model.net(np.repeat(zn[:1][None], 3, axis=1))[0]
    second = model.net(np.concatenate([zn[[0, 0]], zn[[1]]])[None])[0]
    third = model.net(zn[None, :3])[0]
    assert np.allclose(out[:3], [first, second, third], rtol=0, atol=1e-12)


def test_sideslip_bound_limits_the_output(tiny_trained):
    _, path = tiny_trained
    stream = _stream(seconds=1.0)
    stream["vx"] = 0.5
    free = LSTMEstimator(checkpoint=path, max_sideslip_deg=None).run(stream)["vy"].to_numpy()
    bound = LSTMEstimator(checkpoint=path, max_sideslip_deg=1.0).run(stream)["vy"].to_numpy()
    lim = 0.5 * math.tan(math.radians(1.0))
    assert np.all(np.abs(bound) <= lim + 1e-15)
    assert np.array_equal(bound, np.clip(free, -lim, lim))


def test_variant_must_match_the_checkpoint(tiny_trained):
    _, path = tiny_trained
    with pytest.raises(ValueError, match="seq_len 5 requested"):
        LSTMEstimator(checkpoint=path, seq_len=5).reset()
    with pytest.raises(ValueError, match="channels"):
        LSTMEstimator(checkpoint=path, channels="basic").reset()
    with pytest.raises(CheckpointError, match="not found"):
        LSTMEstimator(checkpoint="/nonexistent/model").reset()
    assert LSTMEstimator(checkpoint=path, seq_len=3).required_channels == SENSOR_NAMES
