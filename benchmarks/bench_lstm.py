"""Benchmark of the LSTM estimator (issue 4): training speed, streaming latency, throughput.

Usage::

    python benchmarks/bench_lstm.py --streaming-only                  # short: step, run, memory
    python benchmarks/bench_lstm.py --data /tmp/lstm/train            # full reference grid
    python benchmarks/bench_lstm.py --data /tmp/lstm/train --batches 300 --threads 1

What is measured (all on the machine it runs on; say which when quoting):

- **training** [s/epoch]: Adam steps at batch 32 on the full grid's training split, timed over
  ``--batches`` steps after a warm-up and *extrapolated* to a whole epoch (number of training
  windows / 32 steps), plus the validation pass, timed in full. The wall time to early stop of
  the shipped checkpoints is read from their metadata (measured while training them).
- **streaming** [us/sample]: ``LSTMEstimator.step`` per sample (the NumPy pipelined-window path,
  interface overhead included), the bare NumPy push, eager PyTorch at batch 1 and onnxruntime
  at batch 1 on a whole window per sample, each the median of ``--repeats`` passes over a
  stream.
- **batched** [windows/s]: ``LSTMEstimator.run`` over a 60 s stream, PyTorch and onnxruntime
  on batches of 4096 windows.
- **step and run against the previous paths** (``--streaming-only`` runs only this part and
  the two below): ``LSTMEstimator.step`` (float32 pipelined windows) against the float64 step
  it replaced (:class:`LegacyStepLSTM`), and ``LSTMEstimator.run`` (float32 blocked windows,
  :class:`~estimators.lstm.inference.Float32Windows`) against the float64 run it replaced
  (:class:`LegacyRunLSTM`: chunks of 8192 samples through ``NumpyLSTM.sliding``), each pair
  interleaved in one process, the median of ``--repeats`` passes each, and their ratio; the
  largest differences of the outputs [m/s]: step and run against the previous float64 paths
  and run against the ``step`` loop. The load average (``os.getloadavg()``) is printed before
  and after: absolute times on a shared machine move with it, ratios much less. The same
  medians in CPU time of the process (``time.process_time``, all its threads) are printed too:
  on a machine busy with other jobs they estimate what an idle core would give (the time this
  process waited for a core is left out; the cache and memory bandwidth it shares are not).
- **chunk** (``--chunks 512,2048,8192``): ``run`` throughput for each chunk size, interleaved.
- **memory** [bytes/sample]: traced peak (``tracemalloc``, NumPy's allocations included) of
  ``run`` over a short and a ``--long-s`` stream; the growth per sample is what a longer log
  costs (the stream's own arrays and the output: tens of bytes; a whole-stream projection
  would be 2048 bytes a sample at H = 128 in float32).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def _median_us(fn, n_items: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) / n_items * 1e6)
    return statistics.median(times)


def legacy_step_class():
    """The LSTM estimator with the float64 streaming step it had before the float32 path
    (normalize, hold, project, push through :class:`StreamState`), for comparison."""
    from estimators.lstm.estimator import LSTMEstimator
    from estimators.lstm.inference import StreamState

    class LegacyStepLSTM(LSTMEstimator):
        def _reset(self) -> None:
            super()._reset()
            model = self.model_
            self.held_n_ = np.zeros(len(model.channels))
            self.legacy_ = StreamState(model.net, model.seq_len)

        def _step(self, t, dt, z):
            model = self.model_
            zn = (np.asarray(z) - model.mean) / model.std
            held = np.where(np.isnan(zn), self.held_n_, zn)
            self.held_n_ = held
            vy = self.legacy_.push(model.net.project(held[None])[0])
            j = model.channels.index("vx")
            lim = abs(held[j] * model.std[j] + model.mean[j]) * np.tan(
                np.radians(self.max_sideslip_deg))
            return (float(min(max(vy, -lim), lim)),)

    return LegacyStepLSTM


def legacy_run_class():
    """The LSTM estimator with the float64 ``run`` it had before the float32 blocked windows
    (chunks of 8192 samples, projection and :meth:`NumpyLSTM.sliding` in float64), windowed
    mode only, for comparison; ``step`` is today's."""
    import pandas as pd

    from estimators.base import validate_stream
    from estimators.lstm.estimator import LSTMEstimator, _hold_last_valid

    class LegacyRunLSTM(LSTMEstimator):
        def run(self, stream):
            t, z = validate_stream(stream, self.required_channels)
            self.reset()
            model, chunk = self.model_, 8192
            net, length = model.net, model.seq_len
            vy, held, tail = np.empty(len(t)), self.held_, None
            for a in range(0, len(t), chunk):
                raw = _hold_last_valid(z[a:a + chunk], held)
                held = raw[-1].copy()
                xp = net.project((raw - model.mean) / model.std)
                if tail is None:
                    tail = np.repeat(xp[:1], length - 1, axis=0)
                rows = np.concatenate([tail, xp])
                out = net.sliding(rows, length)
                tail = rows[len(rows) - (length - 1):]
                lim = self._limit(model, raw)
                vy[a:a + chunk] = np.clip(out, -lim, lim)
            return pd.DataFrame({"t": t, "vy": vy})

    return LegacyRunLSTM


def _interleaved(fns: dict, repeats: int, cpu: dict | None = None) -> dict[str, float]:
    """Median wall time [s] of each callable, the callables run in turn ``repeats`` times;
    with ``cpu`` (a dict), also the median CPU time of this process [s] into it."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    cpus: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for label, fn in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times[label].append(time.perf_counter() - t0)
            cpus[label].append(time.process_time() - c0)
    if cpu is not None:
        cpu.update({k: statistics.median(v) for k, v in cpus.items()})
    return {k: statistics.median(v) for k, v in times.items()}


def bench_streaming(name: str, repeats: int, long_s: float, chunks: list[int]) -> dict:
    """Step and run (new vs previous, interleaved), run vs step, chunk sizes, memory growth."""
    import tracemalloc

    from estimators.lstm import estimator as lstm_estimator
    from estimators.lstm.estimator import LSTMEstimator
    from estimators.testing import synthetic_stream

    new = LSTMEstimator(checkpoint=name)
    old = legacy_step_class()(checkpoint=name)
    old_run = legacy_run_class()(checkpoint=name)
    stream = synthetic_stream(duration_s=2.0, seed=1)
    records = stream.to_dict("records")

    def loop(est):
        est.reset()
        return [est.step(r)["vy"] for r in records]

    res: dict = {"load_before": os.getloadavg()}
    loop(new), loop(old)  # warm-up (loads the checkpoint)
    cpu: dict = {}
    med = _interleaved({"new": lambda: loop(new), "old": lambda: loop(old)}, repeats, cpu)
    res["step_us"] = med["new"] / len(records) * 1e6
    res["legacy_step_us"] = med["old"] / len(records) * 1e6
    res["step_cpu_us"] = cpu["new"] / len(records) * 1e6
    res["legacy_step_cpu_us"] = cpu["old"] / len(records) * 1e6
    res["speed_ratio"] = res["legacy_step_us"] / res["step_us"]
    a, b = np.array(loop(new)), np.array(loop(old))
    res["step_vs_legacy_max_abs_m_s"] = float(np.max(np.abs(a - b)))
    res["run_vs_step_max_abs_m_s"] = float(np.max(np.abs(new.run(stream)["vy"].to_numpy() - a)))
    long = synthetic_stream(duration_s=60.0, seed=2)
    ran, ran_old = new.run(long)["vy"].to_numpy(), old_run.run(long)["vy"].to_numpy()
    res["run_vs_legacy_run_max_abs_m_s"] = float(np.max(np.abs(ran - ran_old)))
    med = _interleaved({"new": lambda: new.run(long), "old": lambda: old_run.run(long)},
                       repeats, cpu)
    res["run_windows_s"] = len(long) / med["new"]
    res["legacy_run_windows_s"] = len(long) / med["old"]
    res["run_windows_cpu_s"] = len(long) / cpu["new"]
    res["legacy_run_windows_cpu_s"] = len(long) / cpu["old"]
    res["run_ratio"] = res["run_windows_s"] / res["legacy_run_windows_s"]
    if chunks:
        def run_with(chunk):
            def go():
                saved = lstm_estimator._CHUNK
                lstm_estimator._CHUNK = chunk
                try:
                    new.run(long)
                finally:
                    lstm_estimator._CHUNK = saved
            return go

        med = _interleaved({c: run_with(c) for c in chunks}, repeats)
        res["chunk_windows_s"] = {c: len(long) / t for c, t in med.items()}
    peaks = {}
    # Both lengths beyond two chunks: below one chunk the chunk itself still grows.
    short_s = max(long_s / 4, 2 * lstm_estimator._CHUNK / 200.0)
    for seconds in (short_s, max(long_s, 4 * short_s)):
        s = synthetic_stream(duration_s=seconds, seed=3, steer_amplitude_rad=0.1)
        tracemalloc.start()
        new.run(s)
        peaks[len(s)] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        del s
    (n1, p1), (n2, p2) = sorted(peaks.items())
    res["memory"] = {"samples": [n1, n2], "peak_mib": [p1 / 2**20, p2 / 2**20],
                     "bytes_per_sample": (p2 - p1) / (n2 - n1)}
    res["load_after"] = os.getloadavg()
    return res


def bench_training(data_dir: Path, batches: int, device: str) -> dict:
    import torch

    from estimators.lstm.config import TrainConfig
    from estimators.lstm.network import LateralVelocityLSTM
    from estimators.lstm.train import _Tensors, evaluate, resolve_device
    from estimators.lstm.windows import cut_windows, fit_normalization, split_windows
    from vehicle.dataset import load_dataset

    cfg = TrainConfig()
    dev = resolve_device(device)
    ds = load_dataset(data_dir)
    data = cut_windows(ds.samples, cfg.channels, cfg.seq_len)
    split = split_windows(data, cfg.split, cfg.test_fraction, cfg.val_fraction, cfg.seed)
    tensors = _Tensors(data, fit_normalization(data, split.train), dev)
    torch.manual_seed(0)
    net = LateralVelocityLSTM().to(dev)
    opt = torch.optim.Adam(net.trainable_parameters(), lr=cfg.lr, betas=cfg.betas, eps=cfg.eps)
    order = split.train[np.random.default_rng(0).permutation(len(split.train))]
    warm = 30

    def steps(k0: int, n: int) -> None:
        for b in range(k0, k0 + n):
            x, y = tensors.batch(order[b * 32:(b + 1) * 32])
            opt.zero_grad(set_to_none=True)
            torch.nn.functional.mse_loss(net(x), y).backward()
            opt.step()
        if dev.type == "cuda":
            torch.cuda.synchronize()

    net.train()
    steps(0, warm)
    t0 = time.perf_counter()
    steps(warm, batches)
    per_batch = (time.perf_counter() - t0) / batches
    n_batches = int(np.ceil(len(split.train) / 32))
    t0 = time.perf_counter()
    evaluate(net, tensors, split.val)
    val_s = time.perf_counter() - t0
    return {"device": str(dev), "threads": torch.get_num_threads(),
            "train_windows": len(split.train), "batches_per_epoch": n_batches,
            "ms_per_batch": per_batch * 1e3, "s_per_epoch": per_batch * n_batches + val_s,
            "validation_pass_s": val_s, "measured_batches": batches}


def shipped_training_times() -> dict:
    from estimators.lstm.checkpoint import read_metadata

    out = {}
    for name in ("lstm", "lstm5"):
        try:
            m = read_metadata(name)
        except Exception as exc:  # noqa: BLE001 - report instead
            out[name] = f"unavailable ({exc})"
            continue
        hist = m.get("history", [])
        out[name] = {"epochs": m.get("epochs"), "training_s": m.get("training_seconds"),
                     "s_per_epoch_mean": (sum(r["seconds"] for r in hist) / len(hist)
                                          if hist else None)}
    return out


def bench_inference(repeats: int) -> dict:
    import torch

    from estimators.lstm.checkpoint import load_checkpoint
    from estimators.lstm.estimator import LSTMEstimator
    from estimators.lstm.export import compare, export_onnx, onnx_session, torch_module
    from estimators.lstm.inference import StreamState
    from estimators.testing import synthetic_stream

    est = LSTMEstimator()
    stream = synthetic_stream(duration_s=5.0, seed=1)
    records = stream.to_dict("records")
    est.reset()
    model = est.model_
    res: dict = {}

    def step_loop() -> None:
        est.reset()
        for r in records:
            est.step(r)

    res["step_us"] = _median_us(step_loop, len(records), repeats)
    zn = (stream[list(model.channels)].to_numpy() - model.mean) / model.std
    xp = model.net.project(zn)

    def push_loop() -> None:
        state = StreamState(model.net, model.seq_len)
        for row in xp:
            state.push(row)

    res["numpy_push_us"] = _median_us(push_loop, len(xp), repeats)

    raw = stream[list(model.channels)].to_numpy()
    windows = np.lib.stride_tricks.sliding_window_view(raw, model.seq_len, axis=0)
    windows = np.ascontiguousarray(windows.transpose(0, 2, 1), dtype=np.float32)
    module = torch_module(load_checkpoint("lstm"))
    tw = torch.from_numpy(windows)
    n_small = min(1000, len(windows))  # an empty batch aborts onnxruntime's LSTM kernel

    def torch_loop() -> None:
        with torch.no_grad():
            for k in range(n_small):
                module(tw[k:k + 1])

    res["torch_batch1_us"] = _median_us(torch_loop, n_small, repeats)
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx("lstm", Path(tmp) / "lstm.onnx")
        sess = onnx_session(path)

        def ort_loop() -> None:
            for k in range(n_small):
                sess.run(["vy"], {"window": windows[k:k + 1]})

        res["onnxruntime_batch1_us"] = _median_us(ort_loop, n_small, repeats)
        res["onnx_vs_torch_max_abs_m_s"] = compare("lstm", path, windows)
        big = np.ascontiguousarray(np.tile(windows, (5, 1, 1))[:4096])
        t0 = time.perf_counter()
        for _ in range(repeats):
            sess.run(["vy"], {"window": big})
        res["onnxruntime_batched_windows_s"] = repeats * len(big) / (time.perf_counter() - t0)
        with torch.no_grad():
            t0 = time.perf_counter()
            for _ in range(repeats):
                module(torch.from_numpy(big))
            res["torch_batched_windows_s"] = repeats * len(big) / (time.perf_counter() - t0)
    long = synthetic_stream(duration_s=60.0, seed=2)
    t0 = time.perf_counter()
    for _ in range(repeats):
        est.run(long)
    res["run_windows_s"] = repeats * len(long) / (time.perf_counter() - t0)
    ran = est.run(stream)["vy"].to_numpy()
    est.reset()
    looped = np.array([est.step(r)["vy"] for r in records])
    res["run_vs_step_max_abs_m_s"] = float(np.max(np.abs(ran - looped)))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="full training grid dataset folder "
                    "(study simulate --grid train); training is skipped without it")
    ap.add_argument("--batches", type=int, default=300, help="timed training steps")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--streaming-only", action="store_true",
                    help="only step (new vs previous path), run and memory (a short run)")
    ap.add_argument("--chunks", default="", help="comma list of run chunk sizes [samples] to "
                    "compare (default: none)")
    ap.add_argument("--long-s", type=float, default=600.0,
                    help="length of the long stream of the memory measurement [s]")
    args = ap.parse_args()
    chunks = [int(c) for c in args.chunks.split(",")] if args.chunks else []
    print(f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')}, "
          f"{os.cpu_count()} CPUs, repeats {args.repeats} (medians)")
    for name in ("lstm", "lstm5"):
        st = bench_streaming(name, args.repeats, args.long_s, chunks)
        mem = st["memory"]
        print(f"{name}: step {st['step_us']:.1f} us/sample (float32) vs {st['legacy_step_us']:.1f}"
              f" us (previous float64 path): {st['speed_ratio']:.2f}x; run "
              f"{st['run_windows_s']:,.0f} windows/s (float32 blocks) vs "
              f"{st['legacy_run_windows_s']:,.0f} (previous float64 path): "
              f"{st['run_ratio']:.2f}x; max |step - previous| "
              f"{st['step_vs_legacy_max_abs_m_s']:.2e} m/s, max |run - previous run| "
              f"{st['run_vs_legacy_run_max_abs_m_s']:.2e} m/s, max |run - step| "
              f"{st['run_vs_step_max_abs_m_s']:.2e} m/s; memory peak {mem['peak_mib'][0]:.1f} / "
              f"{mem['peak_mib'][1]:.1f} MiB for {mem['samples'][0]:,} / {mem['samples'][1]:,} "
              f"samples = {mem['bytes_per_sample']:.0f} bytes/sample; load average "
              f"{st['load_before'][0]:.2f} -> {st['load_after'][0]:.2f}")
        print(f"{name}: per CPU second of this process (all its threads; what an idle core "
              f"would give, less the cache and memory bandwidth others share): step "
              f"{st['step_cpu_us']:.1f} vs {st['legacy_step_cpu_us']:.1f} us CPU/sample, run "
              f"{st['run_windows_cpu_s']:,.0f} vs {st['legacy_run_windows_cpu_s']:,.0f} "
              "windows/CPU-s")
        if chunks:
            print(f"{name}: run by chunk [windows/s]: " + ", ".join(
                f"{c}: {w:,.0f}" for c, w in st["chunk_windows_s"].items()))
    if args.streaming_only:
        return
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    if args.data is not None:
        tr = bench_training(args.data, args.batches, args.device)
        print(f"training ({tr['device']}, {tr['threads']} threads, batch 32): "
              f"{tr['ms_per_batch']:.2f} ms/batch over {tr['measured_batches']} batches -> "
              f"{tr['s_per_epoch']:.0f} s/epoch extrapolated to {tr['batches_per_epoch']} "
              f"batches ({tr['train_windows']} training windows) + validation pass "
              f"{tr['validation_pass_s']:.1f} s (included)")
    for name, info in shipped_training_times().items():
        print(f"shipped {name}: {info}")
    inf = bench_inference(args.repeats)
    print(f"streaming: LSTMEstimator.step {inf['step_us']:.1f} us/sample; NumPy push "
          f"{inf['numpy_push_us']:.1f} us; eager torch batch 1 {inf['torch_batch1_us']:.1f} us; "
          f"onnxruntime batch 1 {inf['onnxruntime_batch1_us']:.1f} us")
    print(f"batched: LSTMEstimator.run {inf['run_windows_s']:,.0f} windows/s; torch "
          f"{inf['torch_batched_windows_s']:,.0f}; onnxruntime "
          f"{inf['onnxruntime_batched_windows_s']:,.0f} (batch 4096)")
    print(f"equality: run vs step {inf['run_vs_step_max_abs_m_s']:.2e} m/s; onnxruntime vs "
          f"torch {inf['onnx_vs_torch_max_abs_m_s']:.2e} m/s")


if __name__ == "__main__":
    main()
