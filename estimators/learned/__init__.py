"""Learned estimators beyond the reference LSTM reproduction (issue 11).

One interface for several window networks (feed-forward with delayed inputs, time-delay network,
GRU, temporal convolution network) and a hybrid that corrects a physics estimate:

- :mod:`estimators.learned.features` -- input features (portable channels, a physics estimate),
  their mirror parity and normalization, window taps;
- :mod:`estimators.learned.networks` -- architectures: weight shapes and the float64 NumPy forward
  pass used for inference (no torch needed to run a checkpoint);
- :mod:`estimators.learned.torch_nets` -- the same architectures in PyTorch, for training;
- :mod:`estimators.learned.checkpoint` -- safetensors + JSON checkpoints with provenance;
- :mod:`estimators.learned.estimator` -- the estimators (outputs ``vy`` and ``vy_var``);
- :mod:`estimators.learned.export` -- ONNX export of a checkpoint (raw SI window in, vy and
  vy_var out; a hybrid's physics estimate is an input), behind
  :func:`estimators.onnx_export.export_onnx`;
- :mod:`estimators.learned.train` -- the training protocol (run-level split, early stopping within
  a time budget, resumable); ``python -m estimators.learned.train --help``.
"""
