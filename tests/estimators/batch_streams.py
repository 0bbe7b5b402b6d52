"""A stream that exercises every branch of the classical estimators' step, for the tests that
compare the compiled batch ``run`` with the per-step path.

Rest with an idle accelerometer, reversing, launch, driving with IMU offsets, a stop, and on
top: steering glitches, spikes the gate rejects, NaN/inf bursts, dropouts, samples the
plausibility guard rejects in every channel (vx beyond 100 m/s, a steering step beyond the rate
limit, |ay| and |yaw rate| beyond the friction limit) and gaps in the time stamps (split into
prediction-only sub-steps). Seeded.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

from tests.estimators import faults
from tests.estimators.robust_streams import rest_then_launch


def everything(seed: int = 0) -> pd.DataFrame:
    """About 21 s at 200 Hz (4,000 samples) with every case in it."""
    st = rest_then_launch(seed=seed, rest_s=10.0, drive_s=12.0, reverse=True)
    n = len(st)
    # A stop near the end: the measured speed ramps to 0 and stays there for 0.5 s.
    k0, k1 = int(0.90 * n), int(0.95 * n)
    ramp = np.ones(n)
    ramp[k0:k1] = np.linspace(1.0, 0.0, k1 - k0)
    ramp[k1:] = 0.0
    ramp[int(0.975 * n):] = 1.0  # and off again
    st["vx"] = st["vx"] * ramp
    drive = st.iloc[int(0.5 * n):int(0.9 * n)].copy()
    drive = faults.bias_step(drive)
    drive = faults.spikes(drive, seed=seed)
    drive = faults.steering_glitches(drive, seed=seed)
    drive = faults.nan_bursts(drive, seed=seed)
    drive = faults.dropouts(drive)
    st.iloc[int(0.5 * n):int(0.9 * n)] = drive.to_numpy()
    col = st.columns.get_loc
    at = [int(f * n) for f in (0.6, 0.62, 0.64, 0.66, 0.68, 0.70)]
    st.iloc[at[0], col("vx")] = 150.0  # beyond MAX_SPEED_M_S
    st.iloc[at[1]:at[1] + 3, col("ay")] = 30.0  # beyond the friction limit, a run of three
    st.iloc[at[2], col("yaw_rate")] = 3.0
    st.iloc[at[3]:, col("steering_wheel_angle")] += 0.5  # a step beyond the rate limit
    st.iloc[at[4], col("ay")] = np.inf
    st.iloc[at[5], col("ax")] = np.nan
    # Time gaps of 0.1 s (while driving) and 0.3 s (at rest).
    keep = np.ones(n, bool)
    keep[int(0.72 * n):int(0.72 * n) + 20] = False
    keep[int(0.2 * n):int(0.2 * n) + 60] = False
    return st[keep].reset_index(drop=True)


_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*(?:[eE][-+]?\d+)?|nan|inf)")


def step_loop(est, stream: pd.DataFrame, nis: list | None = None) -> np.ndarray:
    """The outputs of the public ``step`` loop from a reset (rows: samples, columns:
    ``est.outputs``); with ``nis`` a list, each step's (NIS, dof) is appended to it."""
    est.reset()
    out = []
    for sample in stream[["t", *est.required_channels]].to_dict("records"):
        res = est.step(sample)
        out.append([res[o] for o in est.outputs])
        if nis is not None:
            nis.append([est.nis_, est.nis_dof_])
    return np.array(out)


def assert_streaming_goes_on_after_run(est, stream: pd.DataFrame, cut: int,
                                       atol: float) -> None:
    """``run`` on ``stream[:cut]``, then ``step`` on the rest: the step loop's numbers and
    events (the compiled run leaves the state streaming continues from)."""
    head = est.run(stream.iloc[:cut])[list(est.outputs)].to_numpy()
    tail = [[out[o] for o in est.outputs] for out in map(
        est.step, stream.iloc[cut:][["t", *est.required_channels]].to_dict("records"))]
    events = list(est.events_)
    looped = step_loop(est, stream)
    np.testing.assert_allclose(np.vstack([head, tail]), looped, rtol=0, atol=atol)
    assert_same_events(events, est.events_)


def assert_same_events(a: list[tuple[float, str]], b: list[tuple[float, str]],
                       atol: float = 1e-9) -> None:
    """Same events in the same order: equal times and texts, the numbers quoted in the texts
    equal to ``atol`` (the two paths may round the last bit differently)."""
    assert len(a) == len(b), (a, b)
    for (ta, ra), (tb, rb) in zip(a, b, strict=True):
        assert ta == tb, (ta, tb)
        assert _NUMBER.sub("#", ra) == _NUMBER.sub("#", rb), (ra, rb)
        na = [float(v) for v in _NUMBER.findall(ra)]
        nb = [float(v) for v in _NUMBER.findall(rb)]
        np.testing.assert_allclose(na, nb, rtol=0, atol=atol, err_msg=f"{ra} vs {rb}")
