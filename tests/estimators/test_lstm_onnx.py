"""`study export lstm --format onnx`: onnxruntime equals torch on the shipped checkpoints."""

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnxruntime")

from typer.testing import CliRunner  # noqa: E402

from estimators.lstm.checkpoint import read_metadata  # noqa: E402
from estimators.lstm.export import compare, onnx_session  # noqa: E402
from estimators.testing import synthetic_stream  # noqa: E402
from study.cli import app  # noqa: E402

pytestmark = pytest.mark.torch


def _raw_windows(channels, seq_len=5):
    x = np.concatenate([synthetic_stream(duration_s=2.0, seed=s, speed_m_s=v)[list(channels)]
                        .to_numpy() for s, v in ((0, 8.0), (1, 25.0))])
    return np.lib.stride_tricks.sliding_window_view(x, seq_len, axis=0).transpose(0, 2, 1)


@pytest.mark.parametrize("name", ["lstm", "lstm5"])
def test_onnx_export_equals_torch(name, tmp_path):
    out = tmp_path / f"{name}.onnx"
    res = CliRunner().invoke(app, ["export", name, "--format", "onnx", "--out", str(out)])
    assert res.exit_code == 0, res.output
    channels = read_metadata(name)["channels"]
    windows = _raw_windows(channels)
    assert compare(name, out, windows) <= 1e-5
    session = onnx_session(out)
    assert session.get_inputs()[0].shape[1:] == [5, len(channels)]
    props = session.get_modelmeta().custom_metadata_map
    assert props["weights_sha256"] == read_metadata(name)["weights_sha256"]


def test_export_refuses_unknown_format_and_missing_checkpoint(tmp_path):
    out = tmp_path / "x.onnx"
    bad = CliRunner().invoke(app, ["export", "lstm", "--format", "tflite", "--out", str(out)])
    assert bad.exit_code == 2 and not out.exists()
    missing = CliRunner().invoke(app, ["export", str(tmp_path / "nope"), "--out", str(out)])
    assert missing.exit_code == 2 and "not found" in missing.output
