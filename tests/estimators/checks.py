"""Checks of an estimate against the truth, callable with any estimator (issue 23).

Each check takes an estimator *factory* (``make(**params) -> Estimator``; the parameters are
only used where the check needs two configurations of one estimator, e.g. adaptive and told
the noise), runs it on a stream with truth, raises ``AssertionError`` when the estimate is
wrong and returns what it measured (a dict) for the caller's own, stricter assertions.

No bound here is absolute: every check compares the error with the truth's RMS over the checked
interval (``rmse <= ratio * rms(true vy)``, ``ratio`` well below 1: ``vy = 0`` gives 1, ``vy x
2`` about 1, a 0.5 s delay on a manoeuvre at 0.4-0.5 Hz more than 1) and, where there is a
clean run, with the same estimator's clean run (``rmse <= clean_factor * clean + slack *
rms(true vy)``). Every truth comparison's message contains "truth" so the meta-test
(``test_wrong_estimators_fail.py``) can tell it from the other assertions.

The streams are chosen so that the lateral velocity matters: every checked interval must hold
a true vy RMS of at least :data:`MIN_TRUE_RMS_M_S`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from estimators.base import Estimator

Factory = Callable[..., Estimator]

#: The least true-vy RMS [m/s] an interval must hold to be checked: below it, "vy = 0" is
#: nearly right and no relative bound can tell much.
MIN_TRUE_RMS_M_S = 0.05


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(np.asarray(x, dtype=float)))))


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return rms(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))


def assert_follows_truth(vy: np.ndarray, true_vy: np.ndarray, ratio: float, what: str
                         ) -> dict[str, float]:
    """``RMSE(vy - true_vy) <= ratio * RMS(true_vy)``; returns rmse, rms_true and their ratio."""
    vy, true_vy = np.asarray(vy, dtype=float), np.asarray(true_vy, dtype=float)
    assert vy.shape == true_vy.shape and len(vy) > 0, (what, vy.shape, true_vy.shape)
    assert np.all(np.isfinite(vy)), f"{what}: non-finite vy"
    truth = rms(true_vy)
    assert truth >= MIN_TRUE_RMS_M_S, (
        f"{what}: the checked interval's true vy RMS is {truth:.4f} m/s < "
        f"{MIN_TRUE_RMS_M_S} m/s: choose a stream with real lateral velocity")
    err = rmse(vy, true_vy)
    assert err <= ratio * truth, (
        f"{what}: RMSE {err:.4f} m/s > {ratio} x RMS of the truth {truth:.4f} m/s "
        f"(ratio {err / truth:.3f})")
    return {"rmse": err, "rms_true": truth, "ratio": err / truth}


def assert_near_clean(err: float, clean: float, truth_rms: float, clean_factor: float,
                      slack: float, what: str) -> None:
    """``err <= clean_factor * clean + slack * truth_rms`` (the same estimator's clean run)."""
    bound = clean_factor * clean + slack * truth_rms
    assert err <= bound, (
        f"{what}: RMSE {err:.4f} m/s > {clean_factor} x clean {clean:.4f} + {slack} x RMS of "
        f"the truth {truth_rms:.4f} = {bound:.4f} m/s")


def _finite(out: pd.DataFrame, what: str) -> None:
    assert np.all(np.isfinite(out.drop(columns="t").to_numpy())), f"{what}: non-finite output"


# --- the plant's own record (``reference_dlc`` run 2: 70 km/h DLC on mu 1, 21.6 s) ----------
#: The record's lateral velocity is in two stretches, 3-9 s and 15-20 s (true vy RMS 0.34 and
#: 0.31 m/s there, 0.237 m/s over the record).
DLC70_RUN = 2
#: 0.2 s without samples, each where the record's vy is large.
DLC70_GAPS_S = ((4.5, 4.7), (6.5, 6.7), (7.5, 7.7), (15.5, 15.7), (18.5, 18.7))
#: The first lane change: the stretch a wrong start is checked on.
DLC70_LANE_CHANGE_S = (3.0, 9.0)


def dlc70_lane_change(record: pd.DataFrame) -> pd.DataFrame:
    a, b = DLC70_LANE_CHANGE_S
    t = record["t"]
    return record[(t >= a) & (t < b)].reset_index(drop=True)


def dlc70_noisy_ay(record: pd.DataFrame, seed: int = 10, std_m_s2: float = 4.0
                   ) -> pd.DataFrame:
    """The record with ay + N(0, std^2) (a research logger's vibration)."""
    st = record.copy()
    st["ay"] = st["ay"] + np.random.default_rng(seed).normal(0.0, std_m_s2, len(st))
    return st


# --- gaps ------------------------------------------------------------------------------------
def drop_intervals(stream: pd.DataFrame, gaps_s: Sequence[tuple[float, float]]) -> pd.DataFrame:
    """``stream`` without the samples in each ``[start, end)`` [s]: time gaps."""
    t = stream["t"].to_numpy()
    keep = np.ones(len(t), bool)
    for a, b in gaps_s:
        keep &= ~((t >= a) & (t < b))
    return stream[keep]


def check_gaps(make: Factory, stream: pd.DataFrame, gaps_s: Sequence[tuple[float, float]],
               ratio: float, clean_factor: float = 1.1, slack: float = 0.02) -> dict[str, Any]:
    """Time gaps (no samples in ``gaps_s``) are bridged by predictions: on the samples left,
    the RMSE is within ``ratio`` of the truth's RMS and near the clean run's on them."""
    gapped = drop_intervals(stream, gaps_s)
    assert len(gapped) < len(stream), "check_gaps: no sample falls in the gaps"
    out = make().run(gapped)
    _finite(out, "gaps")
    truth = gapped["true_vy"].to_numpy()
    res = assert_follows_truth(out["vy"].to_numpy(), truth, ratio, "gaps")
    clean = make().run(stream)["vy"].to_numpy()[stream.index.get_indexer(gapped.index)]
    res["clean_rmse"] = rmse(clean, truth)
    assert_near_clean(res["rmse"], res["clean_rmse"], res["rms_true"], clean_factor, slack,
                      "gaps")
    return res


# --- convergence -----------------------------------------------------------------------------
def add_to_vy_state(est: Estimator, dv_m_s: float) -> None:
    """Add ``dv_m_s`` to the vy of the carried state (as a test only): field ``x`` of a scan
    estimator's ``carry_``, where vy is the observers' ``VY`` (state vy, r, offsets) or the
    single-track model's ``State.VY`` (the Gaussian filters' vx, vy, r, ...)."""
    from estimators import observers
    from estimators.model import State

    layout = est.carry_layout()
    index = observers.VY if layout is observers.CARRY else State.VY
    est.carry_[layout["x"].start + index] += dv_m_s


def check_converges_from_wrong_start(
        make: Factory, stream: pd.DataFrame, ratio: float, offset_m_s: float = 1.0,
        settle_s: float = 1.0, clean_factor: float = 1.1, slack: float = 0.02,
        perturb: Callable[[Estimator, float], None] = add_to_vy_state) -> dict[str, Any]:
    """After the first sample the state's vy is put ``offset_m_s`` off; ``settle_s`` later the
    estimate follows the truth (within ``ratio`` of its RMS) and is near the right start's.

    Returns also ``gap``: |wrong start - right start| per sample.
    """
    records = stream.to_dict("records")
    est = make().reset()
    first = est.step(records[0])["vy"]
    perturb(est, offset_m_s)
    wrong = np.array([first] + [est.step(rec)["vy"] for rec in records[1:]])
    right = make().run(stream)["vy"].to_numpy()
    t = stream["t"].to_numpy()
    after = t >= t[0] + settle_s
    truth = stream["true_vy"].to_numpy()
    res: dict[str, Any] = assert_follows_truth(wrong[after], truth[after], ratio,
                                               "convergence")
    res["clean_rmse"] = rmse(right[after], truth[after])
    assert_near_clean(res["rmse"], res["clean_rmse"], res["rms_true"], clean_factor, slack,
                      "convergence")
    gap = np.abs(wrong - right)
    # The error was there, and the state carries it.
    assert gap[1:20].max() > 0.5 * abs(offset_m_s), "convergence: the wrong start did not take"
    res["gap"] = gap
    return res


# --- rest ------------------------------------------------------------------------------------
def check_recovers_after_rest(make: Factory, stream: pd.DataFrame, rest_until_s: float,
                              ratio: float, after_s: float = 2.0,
                              rest_bound_m_s: float | None = None) -> dict[str, Any]:
    """At rest (``t < rest_until_s``, true vy 0) |vy| stays within ``rest_bound_m_s``; from
    ``after_s`` after the drive-off on, the estimate follows the truth within ``ratio`` of
    its RMS. Returns also ``out`` (the run) and ``rest_max`` (max |vy| at rest)."""
    out = make().run(stream)
    _finite(out, "rest")
    vy = out["vy"].to_numpy()
    t = stream["t"].to_numpy()
    rest = t < rest_until_s
    rest_max = float(np.abs(vy[rest]).max())
    if rest_bound_m_s is not None:
        assert rest_max <= rest_bound_m_s, f"rest: |vy| {rest_max:.4g} m/s at rest"
    drive = t >= rest_until_s + after_s
    res: dict[str, Any] = assert_follows_truth(vy[drive], stream["true_vy"].to_numpy()[drive],
                                               ratio, "rest: after the drive-off")
    res["rest_max"], res["out"] = rest_max, out
    return res


# --- faults ----------------------------------------------------------------------------------
def check_fault(make: Factory, record: pd.DataFrame,
                fault: Callable[[pd.DataFrame], pd.DataFrame], ratio: float,
                clean_factor: float = 1.1, slack: float = 0.02,
                clean_rmse: float | None = None) -> dict[str, Any]:
    """Through ``fault(record)`` the output is finite and, over the record (samples a fault
    puts in front are not scored), the RMSE is within ``ratio`` of the truth's RMS and near
    the clean run's (``clean_rmse``; computed here when not given)."""
    out = make().run(fault(record))
    _finite(out, "faults")
    n0 = len(out) - len(record)  # the rest fault puts samples in front of the record
    truth = record["true_vy"].to_numpy()
    res: dict[str, Any] = assert_follows_truth(out["vy"].to_numpy()[n0:], truth, ratio,
                                               "faults")
    if clean_rmse is None:
        clean_rmse = rmse(make().run(record)["vy"].to_numpy(), truth)
    res["clean_rmse"] = clean_rmse
    assert_near_clean(res["rmse"], clean_rmse, res["rms_true"], clean_factor, slack, "faults")
    return res


# --- adaptation ------------------------------------------------------------------------------
def check_adaptation(make: Factory, stream: pd.DataFrame, adaptive: Mapping[str, Any],
                     told: Mapping[str, Any], told_factor: float, ratio: float,
                     wrong: Mapping[str, Any] | None = None, wrong_factor: float = 1.0,
                     converged_by_s: float | None = None) -> dict[str, Any]:
    """The filter built with ``adaptive`` parameters follows the truth (within ``ratio`` of
    its RMS) and comes within ``told_factor`` of the filter built with ``told`` (the true
    noise, adaptation off); with ``wrong``, that filter (the wrong noise, adaptation off) is
    ``wrong_factor`` worse than told (the control: the prior really is wrong). With
    ``converged_by_s``, the same holds over ``t >= converged_by_s`` alone (the adaptation has
    converged by then). Returns also the adaptive estimator (``adaptive_est``)."""
    truth = stream["true_vy"].to_numpy()
    runs = {}
    for label, params in (("adaptive", adaptive), ("told", told), ("wrong", wrong)):
        if params is None:
            continue
        est = make(**params)
        out = est.run(stream)
        _finite(out, f"adaptation ({label})")
        runs[label] = (est, out["vy"].to_numpy())
    res: dict[str, Any] = assert_follows_truth(runs["adaptive"][1], truth, ratio, "adaptation")
    res["told_rmse"] = rmse(runs["told"][1], truth)
    res["over_told"] = res["rmse"] / res["told_rmse"]
    assert res["over_told"] <= told_factor, (
        f"adaptation: {res['over_told']:.3f} x the filter told the noise > {told_factor}")
    if converged_by_s is not None:
        late = stream["t"].to_numpy() >= converged_by_s
        late_res = assert_follows_truth(runs["adaptive"][1][late], truth[late], ratio,
                                        f"adaptation after {converged_by_s} s")
        res["late_over_told"] = late_res["rmse"] / rmse(runs["told"][1][late], truth[late])
        assert res["late_over_told"] <= told_factor, (
            f"adaptation after {converged_by_s} s: {res['late_over_told']:.3f} x the filter "
            f"told the noise > {told_factor}")
    if wrong is not None:
        res["wrong_rmse"] = rmse(runs["wrong"][1], truth)
        assert res["wrong_rmse"] > wrong_factor * res["told_rmse"], (
            f"adaptation: the wrong prior costs only {res['wrong_rmse'] / res['told_rmse']:.3f}x")
    res["adaptive_est"] = runs["adaptive"][0]
    return res


# --- the CarMaker log ------------------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[2]
CARMAKER_LOG = ROOT / "tests/data/carmaker/lc_turning.csv"
CARMAKER_MAP = ROOT / "examples/carmaker/map.toml"
CARMAKER_VEHICLE = ROOT / "examples/carmaker/vehicle.toml"
CARMAKER_ESTIMATOR_VEHICLE = ROOT / "examples/carmaker/estimator_vehicle.toml"


@cache
def carmaker_segments() -> tuple[tuple[str, pd.DataFrame], ...]:
    """The CarMaker log's segments (cell label, stream with truth), imported once."""
    from study.logs import import_logs

    ds = import_logs([CARMAKER_LOG], CARMAKER_MAP, CARMAKER_VEHICLE).dataset
    return tuple((str(cell), ds.stream(i)) for i, cell in enumerate(ds.runs["cell"]))


def carmaker_truth_rms() -> dict[str, float]:
    """Segment -> RMS of its true vy [m/s]."""
    return {cell: rms(st["true_vy"]) for cell, st in carmaker_segments()}


#: Segment -> bound on RMSE / RMS(true vy). Measured (ekf, ukf, linear_kf, luenberger,
#: sliding_mode, ekf_mu): lane change 0.149-0.157, turn 0.045-0.050 (kinematic integration
#: 0.012 / 0.013: the log has no sensor offsets); vy = 0: 1.0 / 1.0, vy x 2 (ekf): 0.795 /
#: 0.913, vy 0.5 s late (ekf): 0.641 / 0.304.
CARMAKER_RATIO = {"lc_turning/lane change": 0.25, "lc_turning/turn": 0.1}


def assert_log_rmse(rmse_by_segment: Mapping[str, float], ratio: Mapping[str, float],
                    what: str) -> None:
    """Each segment's RMSE within ``ratio[segment]`` of the RMS of its true vy."""
    truth = carmaker_truth_rms()
    assert set(rmse_by_segment) == set(truth), (what, sorted(rmse_by_segment), sorted(truth))
    # The lane change holds little vy (RMS 0.031 m/s), the turn a lot (0.219 m/s).
    assert max(truth.values()) >= MIN_TRUE_RMS_M_S, truth
    for cell, err in rmse_by_segment.items():
        assert err <= ratio[cell] * truth[cell], (
            f"{what}, {cell}: RMSE {err:.4f} m/s > {ratio[cell]} x RMS of the truth "
            f"{truth[cell]:.4f} m/s (ratio {err / truth[cell]:.3f})")


def check_carmaker_log(make: Factory, ratio: Mapping[str, float] = CARMAKER_RATIO
                       ) -> dict[str, float]:
    """The estimator on each segment of the CarMaker log (as the log runner feeds it: the
    estimators' vehicle file is the factory's business): RMSE within ``ratio[segment]`` of the
    RMS of the segment's true vy. Returns segment -> RMSE."""
    got = {}
    for cell, st in carmaker_segments():
        out = make().run(st)
        _finite(out, f"CarMaker log {cell}")
        got[cell] = rmse(out["vy"].to_numpy(), st["true_vy"].to_numpy())
    assert_log_rmse(got, ratio, "CarMaker log")
    return got
