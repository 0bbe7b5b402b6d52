"""Writing and running ONNX models: the helpers every exporter shares.

:func:`write_onnx` exports a torch module to a file atomically (a temporary file beside it,
then a rename: an interrupted export leaves no partial model); :func:`onnx_session` opens one
single-threaded for streaming use. The exporters (:mod:`estimators.lstm.export`,
:mod:`estimators.learned.export`) import these, and :mod:`estimators.onnx_export` dispatches
to the exporters, so nothing imports in a circle.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from estimators.checkpoint_io import _temp_beside

#: The ONNX operator set of every exported model.
OPSET = 17


def write_onnx(module: Any, inputs: Mapping[str, Any], outputs: Sequence[str],
               props: Mapping[str, str], out: str | os.PathLike) -> Path:
    """Export a torch module (eval mode, float32) to ``out`` with a dynamic batch axis.

    Parameters
    ----------
    module : torch.nn.Module
        Called with the tensors of ``inputs`` as positional arguments, in order.
    inputs : mapping of str -> torch.Tensor
        Graph input names and example tensors (axis 0 is the batch).
    outputs : sequence of str
        Graph output names, in the order the module returns them (axis 0 is the batch).
    props : mapping of str -> str
        The model's metadata properties.
    out : path-like

    Returns
    -------
    Path
        ``out``, checked by ``onnx.checker``.
    """
    import onnx
    import torch

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_beside(out)
    try:
        _export(torch, onnx, module, inputs, outputs, props, tmp)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def _export(torch: Any, onnx: Any, module: Any, inputs: Mapping[str, Any],
            outputs: Sequence[str], props: Mapping[str, str], out: str) -> None:
    axes = {name: {0: "batch"} for name in (*inputs, *outputs)}
    # The TorchScript exporter: the dynamo one needs onnxscript, which this toolkit does not pin.
    # It warns that it is deprecated and that recurrent batch sizes are fixed at export time
    # (not so here: the batch axis is declared dynamic and tested with several sizes).
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, tuple(inputs.values()), out, input_names=list(inputs),
                          output_names=list(outputs), dynamic_axes=axes,
                          opset_version=OPSET, dynamo=False)
    model = onnx.load(out)
    for key, value in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    onnx.save(model, out)


def onnx_session(path: str | os.PathLike) -> Any:
    """An onnxruntime CPU session on ``path``, single-threaded (streaming use)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
