"""Latency and throughput of every learned estimator, with baselines, in one process (issue 11).

Usage::

    python benchmarks/bench_learned.py                        # every shipped learned estimator
    python benchmarks/bench_learned.py --seconds 5 --repeats 3 --estimators lstm,hybrid

What is measured (on the machine it runs on; say which when quoting), on a synthetic 200 Hz
stream of every sensor channel (:func:`estimators.testing.synthetic_stream`, each estimator
reads its own channels):

- **step** [us/sample]: ``Estimator.step`` per sample through the interface (a hybrid's physics
  estimator included), one pass over the stream;
- **run** [windows/s]: ``Estimator.run`` over the same stream (one output per sample, i.e. per
  window; a hybrid's physics pass included);
- **baselines, in the same process**: the reference ``lstm`` / ``lstm5`` on the float64 paths
  they had before the float32 ones (``benchmarks/bench_lstm.py``'s :class:`LegacyStepLSTM` and
  :class:`LegacyRunLSTM`), and each hybrid's physics estimator alone (the network's share is
  the difference).

Every row is measured ``--repeats`` times, the rows interleaved (each repeat visits every row
in turn, so a change in the machine's load hits every row alike), and the median is printed;
so are the ratios of ``lstm`` to its previous paths, and the load average (``os.getloadavg()``)
before, during (the mean of the samples taken after each repeat) and after. The same medians
in CPU time of the process (``time.process_time``, all its threads) estimate what an idle core
would give on a machine busy with other jobs (waiting for a core is left out, sharing the
cache and memory bandwidth is not). The BLAS thread
setting (``OPENBLAS_NUM_THREADS``) is printed: the batched paths of the window networks use
NumPy's default BLAS threads, which cost much on a busy machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_lstm, beside this file


def _rows(names: list[str]) -> list[tuple[str, str, Callable[[], object]]]:
    """(estimator, path, factory) of every row: the estimators and their baselines."""
    from bench_lstm import legacy_run_class, legacy_step_class

    import estimators

    rows: list[tuple[str, str, Callable[[], object]]] = []
    for name in names:
        rows.append((name, "default", lambda n=name: estimators.make(n)))
        if name in ("lstm", "lstm5"):
            rows.append((name, "previous float64 step (baseline)",
                         lambda n=name: legacy_step_class()(checkpoint=n)))
            rows.append((name, "previous float64 run (baseline)",
                         lambda n=name: legacy_run_class()(checkpoint=n)))
            continue
        model_of = getattr(estimators.make(name), "_model", None)  # a window network's
        features = getattr(model_of(), "features", None) if model_of else None
        physics = None if features is None else features.physics
        if physics is not None:
            rows.append((name, f"its physics estimator {physics} alone",
                         lambda p=physics, kw=features.physics_params:
                         estimators.make(p, **kw)))
    return rows


def bench(names: list[str], seconds: float, repeats: int) -> dict:
    """Medians of step [us/sample] and run [windows/s] for every row, interleaved."""
    from estimators.testing import synthetic_stream

    stream = synthetic_stream(duration_s=seconds, seed=1)
    records = stream.to_dict("records")
    n = len(records)
    rows = _rows(names)
    ests = [factory() for _, _, factory in rows]
    measure_step = [not path.endswith("run (baseline)") for _, path, _ in rows]
    measure_run = [not path.endswith("step (baseline)") for _, path, _ in rows]

    def loop(est) -> None:
        est.reset()
        for r in records:
            est.step(r)

    for est in ests:  # warm-up: loads checkpoints and caches
        est.run(stream.iloc[:50])
    load_before = os.getloadavg()
    # Per row: wall and CPU seconds of each pass, step and run.
    walls: dict[str, list[list[float]]] = {k: [[] for _ in rows] for k in ("step", "run")}
    cpus: dict[str, list[list[float]]] = {k: [[] for _ in rows] for k in ("step", "run")}
    loads = []

    def timed(kind: str, i: int, fn: Callable[[], object]) -> None:
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        walls[kind][i].append(time.perf_counter() - t0)
        cpus[kind][i].append(time.process_time() - c0)

    for _ in range(repeats):
        for i, est in enumerate(ests):
            if measure_step[i]:
                timed("step", i, lambda e=est: loop(e))
            if measure_run[i]:
                timed("run", i, lambda e=est: e.run(stream))
        loads.append(os.getloadavg()[0])

    def med(kind: str, i: int, table: dict) -> float | None:
        return statistics.median(table[kind][i]) if table[kind][i] else None

    out = []
    for i, (name, path, _) in enumerate(rows):
        count = getattr(ests[i], "parameter_count", lambda: None)()
        r = {"estimator": name, "path": path, "parameters": count}
        for key, table in (("", walls), ("_cpu", cpus)):
            step, run = med("step", i, table), med("run", i, table)
            r[f"step{key}_us"] = None if step is None else step / n * 1e6
            r[f"run{key}_windows_s"] = None if run is None else n / run
        out.append(r)
    return {"rows": out, "samples": n, "load_before": load_before[0],
            "load_during": statistics.mean(loads), "load_after": os.getloadavg()[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimators", default=None, help="comma list of registered names "
                    "(default: lstm, lstm5 and every learned estimator with a shipped "
                    "checkpoint)")
    ap.add_argument("--seconds", type=float, default=20.0, help="stream length [s]")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    if args.repeats < 1 or args.seconds <= 0:
        ap.error(f"--repeats must be >= 1 and --seconds > 0, got {args.repeats}, {args.seconds}")
    import estimators
    from estimators.learned.checkpoint import SHIPPED, paths

    if args.estimators:
        names = args.estimators.split(",")
    else:
        names = ["lstm", "lstm5", *(s for s in SHIPPED
                                    if s in estimators.available() and paths(s)[0].is_file())]
    res = bench(names, args.seconds, args.repeats)
    print(f"{res['samples']:,} samples at 200 Hz, medians of {args.repeats} interleaved passes; "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')}, "
          f"{os.cpu_count()} CPUs; load average {res['load_before']:.2f} before, "
          f"{res['load_during']:.2f} during, {res['load_after']:.2f} after")
    print()
    print("| estimator | path | parameters | step [us/sample] | run [windows/s] | "
          "step [CPU us/sample] | run [windows/CPU-s] |")
    print("|---|---|---:|---:|---:|---:|---:|")

    def fmt(v: float | None, spec: str) -> str:
        return "-" if v is None else format(v, spec)

    for r in res["rows"]:
        print(f"| {r['estimator']} | {r['path']} | {fmt(r['parameters'], ',')} | "
              f"{fmt(r['step_us'], '.1f')} | {fmt(r['run_windows_s'], ',.0f')} | "
              f"{fmt(r['step_cpu_us'], '.1f')} | {fmt(r['run_cpu_windows_s'], ',.0f')} |")
    by = {(r["estimator"], r["path"]): r for r in res["rows"]}
    for name in ("lstm", "lstm5"):
        if (name, "default") in by:
            new = by[(name, "default")]
            old_step = by[(name, "previous float64 step (baseline)")]["step_us"]
            old_run = by[(name, "previous float64 run (baseline)")]["run_windows_s"]
            print(f"\n{name}: step {old_step / new['step_us']:.2f}x faster, run "
                  f"{new['run_windows_s'] / old_run:.2f}x faster than the previous float64 "
                  "paths (same process, interleaved)", end="")
    print()


if __name__ == "__main__":
    main()
