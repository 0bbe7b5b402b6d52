"""`study export NAME --format onnx` for the learned window networks and hybrids (issue 22).

onnxruntime on the exported graph (float32) equals the estimator's float64 NumPy ``run`` on
every sample's window of two reference DLC records (30 and 70 km/h, the session fixture
``reference_dlc``): vy within 1e-5 m/s, vy_var within a relative 5e-3. Measured over the 12
reference DLC records (``PYTHONPATH=. python benchmarks/learned_onnx.py``, table in README):
max |dvy| <= 6.6e-6 m/s (``portable``; <= 1.9e-6 for the others), max relative dvy_var 1.0e-3
(``hybrid``; the three-member mixture's spread term, a difference of float32 member means, where
the predicted variance is ~1e-7 m^2/s^2) and <= 4.7e-6 for the single networks.
"""

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnxruntime")

from typer.testing import CliRunner  # noqa: E402

import estimators  # noqa: E402
from estimators.learned.checkpoint import SHIPPED, data_dir, load  # noqa: E402
from estimators.learned.estimator import WindowNetEstimator  # noqa: E402
from estimators.learned.export import (  # noqa: E402
    compare,
    export_onnx,
    layout,
    stream_inputs,
)
from estimators.lstm.estimator import LSTMEstimator  # noqa: E402
from estimators.onnx_export import known_names  # noqa: E402
from estimators.onnx_io import onnx_session  # noqa: E402
from estimators.registry import available, get_class  # noqa: E402
from study.cli import app  # noqa: E402

pytestmark = pytest.mark.torch

VY_ATOL_M_S = 1e-5
VAR_RTOL = 5e-3


@pytest.fixture(scope="module")
def exported(tmp_path_factory, torch_one_thread):
    folder = tmp_path_factory.mktemp("onnx")
    return {name: export_onnx(name, folder / f"{name}.onnx") for name in SHIPPED}


@pytest.mark.parametrize("name", SHIPPED)
def test_onnx_equals_numpy_on_reference_dlc(exported, reference_dlc, name):
    est = estimators.make(name)
    session = onnx_session(exported[name])
    for run_id in (0, 2):  # 30 and 70 km/h
        res = compare(est, exported[name], reference_dlc.stream(run_id), session)
        assert res["vy_m_s"] <= VY_ATOL_M_S, (run_id, res)
        assert res["vy_var_rel"] <= VAR_RTOL, (run_id, res)


@pytest.mark.parametrize("name", ["hybrid_ekf", "tcn"])
def test_layout_metadata_and_batch_sizes(exported, reference_dlc, name):
    """The graph's inputs are as its metadata says; any batch size gives the same rows."""
    ckpt = load(name)
    session = onnx_session(exported[name])
    props = session.get_modelmeta().custom_metadata_map
    lay = json.loads(props["layout"])
    assert lay == json.loads(json.dumps(layout(ckpt)))
    assert props["weights_sha256"] == ckpt.metadata["weights_sha256"]
    for inp in session.get_inputs():
        assert inp.shape[1:] == lay["inputs"][inp.name]["shape"][1:]
    assert [o.name for o in session.get_outputs()] == list(lay["outputs"])
    if name == "hybrid_ekf":
        assert lay["inputs"]["window"]["channels"] == ["ay", "yaw_rate", "vx"]
        assert lay["inputs"]["physics"]["columns"] == ["vy", "yaw_rate"]
        assert lay["inputs"]["physics"]["estimator"] == "ekf"
    inputs = stream_inputs(estimators.make(name), reference_dlc.stream(1))
    rows = slice(1000, 1003)
    full = session.run(None, {k: v[rows] for k, v in inputs.items()})
    for i in range(3):
        one = session.run(None, {k: v[rows][i:i + 1] for k, v in inputs.items()})
        for a, b in zip(full, one, strict=True):
            np.testing.assert_allclose(b[0], a[i], rtol=1e-6, atol=1e-7)
    if name == "hybrid_ekf":  # vy = physics vy at tap 0 + correction
        vy, _, corr = full
        np.testing.assert_allclose(vy, inputs["physics"][rows][:, -1, 0] + corr, atol=1e-6)


def test_every_registered_learned_estimator_is_exportable():
    learned = [n for n in available()
               if issubclass(get_class(n), WindowNetEstimator | LSTMEstimator)]
    assert set(learned) <= set(known_names())
    assert {"lstm", "lstm5", "ffn", "gru", "tcn", "tdnn", "hybrid", "hybrid_ekf",
            "portable"} <= set(known_names())


def test_cli_export_ffn_and_a_checkpoint_path(tmp_path, torch_one_thread):
    out = tmp_path / "ffn.onnx"
    args = ["export", "ffn", "--format", "onnx", "--out", str(out)]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert onnx_session(out).get_inputs()[0].shape == ["batch", 7, 5]
    again = CliRunner().invoke(app, args)  # an existing file only with --force
    assert again.exit_code == 2 and "--force" in again.output
    assert CliRunner().invoke(app, [*args, "--force"]).exit_code == 0
    for suffix in (".json", ".safetensors"):  # a checkpoint given by path, dispatched by kind
        shutil.copy(data_dir() / f"ffn{suffix}", tmp_path / f"mine{suffix}")
    by_path = tmp_path / "mine.onnx"
    res = CliRunner().invoke(app, ["export", str(tmp_path / "mine.json"), "--out",
                                   str(by_path)])
    assert res.exit_code == 0, res.output
    props = onnx_session(by_path).get_modelmeta().custom_metadata_map
    assert props["weights_sha256"] == load("ffn").metadata["weights_sha256"]


def test_cli_export_errors_are_one_line(tmp_path):
    out = tmp_path / "x.onnx"
    res = CliRunner().invoke(app, ["export", "nosuch", "--format", "onnx", "--out", str(out)])
    assert res.exit_code == 2 and not out.exists()
    text = " ".join(res.output.split())
    assert "not found" in text
    for name in ("lstm", "ffn", "gru", "tcn", "tdnn", "hybrid_ekf", "portable"):
        assert name in text
    (tmp_path / "foreign.json").write_text('{"format": "something-else"}')
    res = CliRunner().invoke(app, ["export", str(tmp_path / "foreign"), "--out", str(out)])
    assert res.exit_code == 2 and "something-else" in res.output and not out.exists()
    res = CliRunner().invoke(app, ["export", str(tmp_path / "w.pt"), "--out", str(out)])
    assert res.exit_code == 2 and "pickle" in res.output
