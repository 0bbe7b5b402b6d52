"""The reference LSTM estimator of lateral velocity (Kong et al. 2022, Table 2) and variants.

Layout (small role-based modules):

- :mod:`estimators.lstm.config` -- channel sets and the frozen :class:`TrainConfig`;
- :mod:`estimators.lstm.windows` -- windows cut per run, normalization, splits (NumPy only);
- :mod:`estimators.lstm.network` -- the PyTorch network (one bias vector per gate);
- :mod:`estimators.lstm.inference` -- the same network in NumPy (float32 windowed ``run`` and
  streaming ``step``; float64 reference and stateful mode);
- :mod:`estimators.lstm.checkpoint` -- safetensors weights + JSON metadata, no code execution;
- :mod:`estimators.lstm.train` -- the reference training protocol (PyTorch);
- :mod:`estimators.lstm.estimator` -- the :class:`~estimators.base.Estimator` classes
  registered as ``lstm`` and ``lstm5``;
- :mod:`estimators.lstm.export` -- ONNX export.

Importing this package, the config, data, inference, checkpoint or estimator module never
imports torch: a shipped checkpoint runs in NumPy. Only training and export need torch.
"""
