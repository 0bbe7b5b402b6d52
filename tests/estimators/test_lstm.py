"""The LSTM estimators: network, checkpoints, streaming inference (torch-marked)."""

import hashlib
import json
import math
import pickle
import shutil

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from estimators.lstm import estimator as lstm_estimator  # noqa: E402
from estimators.lstm.checkpoint import (  # noqa: E402
    COVERED_KEYS,
    CheckpointError,
    integrity_digest,
    load_checkpoint,
    read_metadata,
    save_checkpoint,
    upgrade_checkpoint,
)
from estimators.lstm.estimator import RUN_STEP_ATOL_M_S, LSTMEstimator  # noqa: E402
from estimators.lstm.inference import (  # noqa: E402
    Float32StreamState,
    Float32Windows,
    NumpyLSTM,
    StreamState,
)
from estimators.lstm.network import LateralVelocityLSTM, parameter_count  # noqa: E402
from estimators.lstm.windows import Normalization  # noqa: E402
from estimators.testing import check_estimator, synthetic_stream  # noqa: E402
from vehicle.channels import SENSOR_NAMES  # noqa: E402

pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("torch_one_thread")]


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
def random_ckpt(tmp_path_factory):
    """(weights, checkpoint path) of a seeded, untrained seq_len 3 network (random weights
    exercise every gate; training would only cost time here)."""
    return _random_checkpoint(tmp_path_factory.mktemp("ckpt"))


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
def test_save_load_round_trip_gives_identical_outputs(random_ckpt):
    weights, path = random_ckpt
    ckpt = load_checkpoint(path)
    for k, v in weights.items():
        assert np.array_equal(ckpt.weights[k], v)
    assert ckpt.seq_len == 3 and ckpt.channels == SENSOR_NAMES
    assert ckpt.metadata["dataset"]["hash"] == "none"
    stream = synthetic_stream()
    a = LSTMEstimator(checkpoint=path).run(stream)
    b = LSTMEstimator(checkpoint=str(path.with_suffix(".json"))).run(stream)
    assert np.array_equal(a["vy"].to_numpy(), b["vy"].to_numpy())
    # and a reloaded copy written again gives the same bytes
    again = save_checkpoint(path.parent / "again", ckpt.weights, {
        k: v for k, v in ckpt.metadata.items()
        if not k.startswith(("format", "weights_", "integrity_"))})
    assert again.read_bytes() == path.read_bytes()


def _forge(meta_path, **changes):
    """Edit a checkpoint's JSON and re-sign it as a forger could (both hashes recomputed): what
    then stops the file must be a check of the content itself."""
    d = json.loads(meta_path.read_text())
    d.update(changes)
    d["integrity_sha256"] = integrity_digest(d)
    meta_path.write_text(json.dumps(d))


@pytest.fixture()
def ckpt_copy(random_ckpt, tmp_path):
    _, path = random_ckpt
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
    _forge(meta, weights_sha256=hashlib.sha256(w.read_bytes()).hexdigest())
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
    _forge(meta, weights_sha256=hashlib.sha256(blob).hexdigest())
    with pytest.raises(CheckpointError, match="safetensors"):
        load_checkpoint(ckpt_copy)
    with pytest.raises(CheckpointError):
        LSTMEstimator(checkpoint=ckpt_copy).reset()
    assert not marker.exists()


# --- the estimator -------------------------------------------------------------------------------
@pytest.mark.parametrize("stateful", [False, True])
def test_step_equals_run_and_conforms(random_ckpt, stateful):
    _, path = random_ckpt
    est = LSTMEstimator(checkpoint=path, stateful=stateful)
    check_estimator(est)
    stream = synthetic_stream(duration_s=2.0, seed=4)
    ran = est.run(stream)["vy"].to_numpy()
    est.reset()
    looped = np.array([est.step(r)["vy"] for r in stream.to_dict("records")])
    # Stateful: float64 both ways. Windowed: step is float32, within the stated tolerance.
    atol = 1e-9 if stateful else RUN_STEP_ATOL_M_S
    assert est.tags.run_matches_step_atol == RUN_STEP_ATOL_M_S
    assert np.max(np.abs(ran - looped)) < atol
    # step() continues a stream after run() as the step loop would
    est.run(stream.iloc[:150])
    cont = [est.step(r)["vy"] for r in stream.iloc[150:].to_dict("records")]
    assert np.max(np.abs(np.array(cont) - looped[150:])) < atol


def test_before_the_window_is_full_it_is_padded_with_the_first_sample(random_ckpt):
    _, path = random_ckpt
    est = LSTMEstimator(checkpoint=path, max_sideslip_deg=None)
    stream = synthetic_stream(duration_s=0.1)
    out = est.run(stream)["vy"].to_numpy()
    model = est.model_
    zn = (stream[list(SENSOR_NAMES)].to_numpy() - model.mean) / model.std
    first = model.net(np.repeat(zn[:1][None], 3, axis=1))[0]
    second = model.net(np.concatenate([zn[[0, 0]], zn[[1]]])[None])[0]
    third = model.net(zn[None, :3])[0]
    want = np.array([first, second, third])
    # run is float32: equal to the float64 reference to float32 rounding (1e-6 relative),
    # far below what another padding would change (the three windows differ by far more).
    tol = 1e-5 * np.max(np.abs(want))
    assert np.max(np.abs(out[:3] - want)) < tol
    assert min(abs(first - second), abs(second - third)) > 100 * tol


def test_sideslip_bound_limits_the_output(random_ckpt):
    _, path = random_ckpt
    stream = synthetic_stream(duration_s=1.0)
    stream["vx"] = 0.5
    free = LSTMEstimator(checkpoint=path, max_sideslip_deg=None).run(stream)["vy"].to_numpy()
    bound = LSTMEstimator(checkpoint=path, max_sideslip_deg=1.0).run(stream)["vy"].to_numpy()
    lim = 0.5 * math.tan(math.radians(1.0))
    assert np.all(np.abs(bound) <= lim + 1e-15)
    assert np.array_equal(bound, np.clip(free, -lim, lim))


def test_variant_must_match_the_checkpoint(random_ckpt):
    _, path = random_ckpt
    with pytest.raises(ValueError, match="seq_len 5 requested"):
        LSTMEstimator(checkpoint=path, seq_len=5).reset()
    with pytest.raises(ValueError, match="channels"):
        LSTMEstimator(checkpoint=path, channels="basic").reset()
    with pytest.raises(CheckpointError, match="not found"):
        LSTMEstimator(checkpoint="/nonexistent/model").reset()
    assert LSTMEstimator(checkpoint=path, seq_len=3).required_channels == SENSOR_NAMES


# --- float32 streaming, chunked run ---------------------------------------------------------------
def test_float32_stream_is_the_float64_pipeline_to_float32_rounding(random_ckpt):
    _, path = random_ckpt
    est = LSTMEstimator(checkpoint=path)
    est.reset()
    m = est.model_
    raw = synthetic_stream(duration_s=2.0, seed=5)[list(m.channels)].to_numpy()
    ref = StreamState(m.net, m.seq_len)
    fast = Float32StreamState(m.net, m.mean, m.std, m.seq_len)
    want = np.array([ref.push(r) for r in m.net.project((raw - m.mean) / m.std)])
    got = np.array([fast.push(r) for r in raw])
    # float32 has 24 bits: relative to the output scale the difference is a few ulp of
    # float32 accumulated over one window, far inside the stated tolerance.
    scale = np.max(np.abs(want))
    assert np.max(np.abs(got - want)) <= 1e-5 * scale
    assert np.max(np.abs(got - want)) < RUN_STEP_ATOL_M_S
    assert not np.array_equal(got, want)  # it is the float32 path, not the float64 one


def test_pickled_float32_stream_keeps_its_buffers_linked(random_ckpt):
    _, path = random_ckpt
    est = LSTMEstimator(checkpoint=path).reset()
    recs = synthetic_stream(duration_s=0.5).to_dict("records")
    for r in recs[:40]:
        est.step(r)
    twin = pickle.loads(pickle.dumps(est))
    assert np.shares_memory(twin.windows_._h_rest, twin.windows_.h)
    a = [est.step(r)["vy"] for r in recs[40:]]
    b = [twin.step(r)["vy"] for r in recs[40:]]
    assert a == b


def test_run_is_chunked_and_equals_the_unchunked_run(random_ckpt, monkeypatch):
    _, path = random_ckpt
    stream = synthetic_stream(duration_s=5.0, seed=6)
    stream.loc[stream.index[95:140], "ay"] = np.nan  # a gap across a chunk boundary
    for stateful in (False, True):
        whole = LSTMEstimator(checkpoint=path, stateful=stateful).run(stream)["vy"].to_numpy()
        seen = []
        # The network's input per chunk: projected (stateful, float64) or pushed as a block.
        cls, name = (NumpyLSTM, "project") if stateful else (Float32Windows, "push")
        original = getattr(cls, name)

        def spy(self, x, _seen=seen, _original=original):
            _seen.append(len(x))
            return _original(self, x)

        monkeypatch.setattr(cls, name, spy)
        monkeypatch.setattr(lstm_estimator, "_CHUNK", 100)
        est = LSTMEstimator(checkpoint=path, stateful=stateful)
        chunked = est.run(stream)["vy"].to_numpy()
        monkeypatch.undo()
        assert len(seen) == 10 and max(seen) == 100  # 1000 samples in chunks of 100
        # Float64 (stateful): the same arithmetic. Float32 blocks: a row's product may be
        # rounded in another order when the block's shape changes (float32 ulp, 6e-8).
        atol = 1e-12 if stateful else 1e-6 * np.max(np.abs(whole))
        np.testing.assert_allclose(chunked, whole, rtol=0, atol=atol)
        # ... and step() continues after a chunked run as after a whole one
        rec = stream.iloc[-1].to_dict()
        nxt = {**rec, "t": rec["t"] + 0.005}
        ref = LSTMEstimator(checkpoint=path, stateful=stateful)
        ref.run(stream)
        assert est.step(nxt)["vy"] == pytest.approx(ref.step(nxt)["vy"], abs=atol)


def test_run_memory_does_not_grow_with_the_projection(monkeypatch):
    # A full-stream projection costs 4H x 8 = 4096 bytes a sample (H = 128); chunked, the
    # growth per sample is the stream's and the output's own arrays (a few hundred bytes).
    import tracemalloc

    est = LSTMEstimator(checkpoint="lstm5")
    est.reset()
    monkeypatch.setattr(lstm_estimator, "_CHUNK", 2048)
    peaks = {}
    for n_s in (40.0, 160.0):
        stream = synthetic_stream(duration_s=n_s, seed=1, steer_amplitude_rad=0.1)
        tracemalloc.start()
        est.run(stream)
        peaks[len(stream)] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    (n1, p1), (n2, p2) = sorted(peaks.items())
    per_sample = (p2 - p1) / (n2 - n1)
    assert per_sample < 1024, f"{per_sample:.0f} bytes/sample"


# --- checkpoint integrity: everything that affects the output ------------------------------------
@pytest.mark.parametrize(
    ("field", "edit"),
    [
        ("normalization", lambda d: d["normalization"]["ay"].update(std=2 * d["normalization"]
                                                                      ["ay"]["std"])),
        ("channels", lambda d: d["channels"].reverse()),
        ("seq_len", lambda d: d.update(seq_len=4)),
        ("hidden_size", lambda d: d.update(hidden_size=16)),
        ("dense_size", lambda d: d.update(dense_size=8)),
        ("architecture", lambda d: d.update(architecture="GRU")),
        ("weights_sha256", lambda d: d.update(weights_sha256="0" * 64)),
    ],
)
def test_editing_what_affects_the_output_is_refused(ckpt_copy, field, edit):
    meta = ckpt_copy.with_suffix(".json")
    d = json.loads(meta.read_text())
    edit(d)
    meta.write_text(json.dumps(d, indent=2))
    assert field in COVERED_KEYS
    with pytest.raises(CheckpointError, match=r"m\.json: integrity SHA-256"):
        read_metadata(ckpt_copy)
    with pytest.raises(CheckpointError, match=r"m\.json"):
        LSTMEstimator(checkpoint=ckpt_copy).run(synthetic_stream(duration_s=0.1))


def test_training_provenance_may_be_annotated(ckpt_copy):
    stream = synthetic_stream(duration_s=1.0)
    before = LSTMEstimator(checkpoint=ckpt_copy).run(stream)["vy"].to_numpy()
    meta = ckpt_copy.with_suffix(".json")
    d = json.loads(meta.read_text())
    d["dataset"] = {"hash": "other", "n_runs": 3}
    d.update(history=[], losses={"validation": 1.0}, command="study train ...",
             training_data_fingerprint={"grid": "train", "simulator": "abc"})
    meta.write_text(json.dumps(d, indent=1))
    after = LSTMEstimator(checkpoint=ckpt_copy).run(stream)["vy"].to_numpy()
    assert np.array_equal(before, after)


def test_only_covered_fields_reach_the_network(random_ckpt):
    # Drop every field the integrity hash does not cover: the estimate is bit-identical, so no
    # uncovered field can change the output.
    weights, path = random_ckpt
    ckpt = load_checkpoint(path)
    covered = {k: v for k, v in ckpt.metadata.items() if k in COVERED_KEYS}
    stream = synthetic_stream(duration_s=1.0)
    full = LSTMEstimator(checkpoint=path)
    full.run(stream)
    bare = LSTMEstimator(checkpoint=path)
    bare.model_ = lstm_estimator._model_from(weights, covered)
    a = full.run(stream)["vy"].to_numpy()
    b = bare.run(stream)["vy"].to_numpy()
    assert np.array_equal(a, b)


def test_format_1_is_refused_and_upgraded_with_its_weights_unchanged(ckpt_copy):
    meta = ckpt_copy.with_suffix(".json")
    w = ckpt_copy.with_suffix(".safetensors")
    d = json.loads(meta.read_text())
    del d["integrity_sha256"]
    d["format_version"] = 1
    meta.write_text(json.dumps(d))
    with pytest.raises(CheckpointError, match="m.json: checkpoint format version 1 has no "
                                              "integrity hash.*upgrade_checkpoint"):
        read_metadata(ckpt_copy)
    weights_before = w.read_bytes()
    upgrade_checkpoint(ckpt_copy)
    assert w.read_bytes() == weights_before
    assert read_metadata(ckpt_copy)["format_version"] == 2
    with pytest.raises(CheckpointError, match="only version 1"):
        upgrade_checkpoint(ckpt_copy)


def test_info_reports_the_integrity_hash(random_ckpt):
    _, path = random_ckpt
    info = LSTMEstimator(checkpoint=path).info()
    assert info["integrity_sha256"] == read_metadata(path)["integrity_sha256"]
    assert LSTMEstimator(checkpoint=path).parameter_count() == info["parameter_count"]


@pytest.mark.parametrize("param, value", [("seq_len", 10**6), ("hidden_size", 10**5),
                                          ("max_epochs", 10**9), ("seed", 2**40)])
def test_an_absurd_network_size_is_refused_before_any_work(param, value):
    """Issue 21: the learned estimators' open-ended sizes took any value (a window of a million
    samples or 100,000 units would fill the memory, or train for days) before a bound."""
    from estimators.validation import InvalidParameterError

    with pytest.raises(InvalidParameterError, match=f"parameter '{param}'"):
        LSTMEstimator(**{param: value}).reset()


@pytest.mark.parametrize("changes, says", [
    ({"hidden_size": 10**5}, r"hidden_size: expected an integer in \[1, 1024\], got 100000"),
    ({"batch_size": 10**9}, r"batch_size: expected an integer in \[1, 65536\]"),
    ({"lr": 10.0}, r"lr, eps: expected 0 < lr <= 1"),
    ({"betas": (0.9, 1.5)}, r"betas: expected two values in \[0, 1\)"),
])
def test_training_configurations_are_bounded(changes, says):
    from estimators.learned.train import LearnedTrainConfig
    from estimators.lstm.config import TrainConfig
    from vehicle.config import ConfigError, from_mapping

    with pytest.raises(ValueError, match=says):
        TrainConfig(**changes)
    for key, value in (("batch_size", 10**9), ("budget_s", 1e9), ("taps", [10**6, 0]),
                       ("seed", 2**40)):
        with pytest.raises(ConfigError, match=rf"^{key}(\[0\])?: expected "):
            from_mapping(LearnedTrainConfig, {key: value})
