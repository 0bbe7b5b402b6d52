"""The study runner end to end on a tiny study: outputs, report tables, resume, Dask, failures."""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest

from estimators.base import Estimator
from study.metrics import METRIC_INFO
from study.report import TABLE_METRICS, write_report
from study.runner import run_on_dataset, run_study

ACCURACY = ["rmse_vy", "mae_vy", "max_abs_error_vy", "rmse_sideslip_deg", "nrmse_vy"]


def accuracy_table(metrics: pd.DataFrame) -> pd.DataFrame:
    """The deterministic part of a metrics table (timings vary from run to run)."""
    m = metrics[metrics["metric"] != "us_per_step"]
    return m.sort_values(["estimator", "cell", "metric"]).reset_index(drop=True)


def parse_tables(text: str) -> dict[str, dict[tuple[str, float, float], str]]:
    """metric -> {(estimator, speed, mu): cell text} from the report's mu x speed tables."""
    out = {}
    for block in text.split("<!-- metric: ")[1:]:
        metric, rest = block.split(" -->", 1)
        lines = []
        for ln in rest.strip().splitlines():  # the table: the "|" lines right after the marker
            if not ln.startswith("|"):
                break
            lines.append(ln)
        header = [h.strip() for h in lines[0].strip("|").split("|")]
        speeds = [float(h.split()[0]) for h in header[2:]]
        table = {}
        for ln in lines[2:]:
            parts = [p.strip() for p in ln.strip("|").split("|")]
            mu, est = float(parts[0]), parts[1]
            for s, v in zip(speeds, parts[2:], strict=True):
                table[(est, s, mu)] = v
        out[metric] = table
    return out


def test_end_to_end_outputs_and_tables_match_metrics_csv(tiny_run):
    result, out, cache = tiny_run
    for name in ("report.md", "metrics.csv", "metrics.parquet", "estimates.parquet",
                 "figures/vy_40kmh.png", "figures/rmse_by_cell.png", "figures/mae_by_cell.png",
                 "figures/nrmse_heatmap.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert not list(out.rglob("*.tmp"))
    csv = pd.read_csv(out / "metrics.csv")
    pq = pd.read_parquet(out / "metrics.parquet")
    assert list(csv.columns[:2]) == ["estimator", "cell"] and "metric" in csv and "value" in csv
    assert len(csv) == len(pq)
    assert np.allclose(csv["value"], pq["value"], equal_nan=True)
    # every estimator x cell x accuracy metric is there, finite
    acc = csv[csv["metric"].isin(ACCURACY)]
    assert len(acc) == 2 * 2 * len(ACCURACY)
    assert np.isfinite(acc["value"]).all()
    # the EKF gives a covariance: NEES and NIS for it only
    assert set(csv[csv["metric"] == "nees_mean"]["estimator"]) == {"ekf"}
    assert set(csv[csv["metric"] == "nis_mean"]["estimator"]) == {"ekf"}
    # the appendix's tables hold exactly metrics.csv's values (the compute cost: timings.md
    # and timings.csv), best per cell in bold
    text = (out / "report.md").read_text()
    tables = parse_tables((out / "appendix.md").read_text() + (out / "timings.md").read_text())
    assert set(TABLE_METRICS) | {"us_per_step"} <= set(tables)
    assert "us_per_step" not in set(csv["metric"])
    timings = pd.read_csv(out / "timings.csv")
    for metric in (*TABLE_METRICS, "us_per_step"):
        info = METRIC_INFO[metric]
        rows = (timings if metric == "us_per_step" else csv)
        rows = rows[rows["metric"] == metric]
        assert len(tables[metric]) == len(rows) == 4
        for _, r in rows.iterrows():
            shown = tables[metric][(r["estimator"], r["speed_kmh"], r["mu"])]
            assert shown.strip("*") == info.format(r["value"]), (metric, r["estimator"])
            best = rows[rows["cell"] == r["cell"]]["value"].min()
            assert shown.startswith("**") == (r["value"] == best), (metric, r["cell"])
    # estimates: both estimators, both cells, full length
    est = pd.read_parquet(out / "estimates.parquet")
    n = len(result.truth) // 2
    assert est.groupby(["estimator", "cell"]).size().tolist() == [n] * 4
    # provenance and the warm-up policy are stated
    assert result.provenance["dataset_hash"] in text
    assert "first 1 s of every record are excluded" in text
    assert "2000, 2001" in text  # seeds
    # the kinematic integrator drifts: far worse than the EKF everywhere
    rm = csv[csv["metric"] == "rmse_vy"].set_index(["estimator", "cell"])["value"]
    for cell in result.cells["cell"]:
        assert rm[("ekf", cell)] < rm[("kinematic", cell)]


class CountingHook:
    """Progress hook that stops the run (as Ctrl-C would) after ``stop_after`` estimates."""

    def __init__(self, stop_after: int | None = None) -> None:
        self.stop_after = stop_after
        self.estimated = 0

    def start(self, stage, total):
        pass

    def advance(self, stage, n=1):
        if stage == "estimate" and n > 0:
            self.estimated += n
            if self.stop_after is not None and self.estimated >= self.stop_after:
                raise KeyboardInterrupt


def test_resume_after_interruption_redoes_only_missing_work(tiny_run, tiny_study, primed_cache,
                                                            tmp_path):
    full, _, _ = tiny_run
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_study(tiny_study, out, cache_dir=primed_cache, workers=1,
                  progress=CountingHook(stop_after=1))
    saved = list((primed_cache / "estimates").glob("*.parquet"))
    assert len(saved) == 1
    assert not list(primed_cache.rglob("*.tmp"))
    assert not (out / "metrics.csv").exists()  # nothing half-written
    again = run_study(tiny_study, out, cache_dir=primed_cache, workers=1)
    assert again.stats["simulated"] is False
    assert (again.stats["estimated"], again.stats["cached"]) == (3, 1)
    pd.testing.assert_frame_equal(accuracy_table(again.metrics), accuracy_table(full.metrics))
    third = run_study(tiny_study, out, cache_dir=primed_cache, workers=1)
    assert (third.stats["estimated"], third.stats["cached"]) == (0, 4)


def test_dask_cluster_gives_the_local_table(tiny_run, tiny_study, primed_cache, tmp_path):
    from distributed import LocalCluster

    full, _, _ = tiny_run
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        res = run_study(tiny_study, tmp_path / "dask", cache_dir=primed_cache,
                        scheduler=cluster.scheduler_address)
    assert res.stats["estimated"] == 4
    assert res.provenance["execution"].startswith("Dask cluster")
    pd.testing.assert_frame_equal(accuracy_table(res.metrics), accuracy_table(full.metrics))


class Boom(Estimator):
    """Test estimator that raises in the middle of a stream."""

    required_channels = ("vx",)

    def _step(self, t, dt, z):
        if t > 1.0:
            raise RuntimeError("boom at 1 s")
        return (0.0,)


class NaNs(Estimator):
    """Test estimator that returns NaN after 2 s."""

    required_channels = ("vx",)

    def _step(self, t, dt, z):
        return (math.nan if t > 2.0 else 0.0,)


def test_failing_estimators_are_reported_and_the_rest_completes(tiny_run, tiny_study,
                                                                primed_cache, tmp_path):
    out = tmp_path / "out"
    from study.tasks import EstimatorEntry

    res = run_study(tiny_study, out, estimators=["kinematic", EstimatorEntry("boom", Boom),
                                                 EstimatorEntry("nan", NaNs)],
                    cache_dir=primed_cache, workers=1)
    report = write_report(res, out).read_text()
    f = res.failures.set_index(["estimator", "cell"])["error"]
    cells = list(res.cells["cell"])
    assert sorted(f.index) == sorted([(e, c) for e in ("boom", "nan") for c in cells])
    assert all("boom at 1 s" in f[("boom", c)] for c in cells)
    assert all("non-finite vy" in f[("nan", c)] and "t = 2.005" in f[("nan", c)]
               for c in cells)
    csv = pd.read_csv(out / "metrics.csv")
    ok = csv[(csv["estimator"] == "kinematic") & csv["metric"].isin(ACCURACY)]
    assert len(ok) == 2 * len(ACCURACY) and np.isfinite(ok["value"]).all()
    bad = csv[csv["estimator"] == "boom"]
    assert bad["value"].isna().all() and bad["error"].str.contains("boom at 1 s").all()
    assert "FAILED" in report and "boom at 1 s" in report
    # failures are not cached: only the kinematic estimates are
    assert len(list((primed_cache / "estimates").glob("*.parquet"))) == 2


def test_run_on_dataset_takes_a_built_dataset(tiny_run, tmp_path):
    from vehicle.dataset import load_dataset

    full, _, cache = tiny_run
    folder = next(p for p in (cache / "datasets").iterdir() if p.is_dir())
    ds = load_dataset(folder)
    res = run_on_dataset(ds, ["ekf"], tmp_path / "logs", workers=1)
    assert list(res.cells["cell"]) == ["v40_mu0.5", "v40_mu1"]  # derived from the runs
    assert (tmp_path / "logs" / "metrics.csv").is_file()
    # no warm-up given: every sample is scored, so the RMSE differs from the study's
    assert res.warmup.exclude_s == 0.0
    n = res.metrics.query("metric == 'n_samples'")["value"].iloc[0]
    assert n == len(ds.stream(0))


def test_cli_run_and_list(tiny_run, tiny_study_file, primed_cache, tmp_path):
    from typer.testing import CliRunner

    from study.cli import app

    runner = CliRunner()
    out = tmp_path / "cli"
    r = runner.invoke(app, ["run", "--config", str(tiny_study_file), "--out", str(out),
                            "--estimators", "kinematic", "--cache", str(primed_cache),
                            "--workers", "1", "--quiet"])
    assert r.exit_code == 0, r.output
    csv = pd.read_csv(out / "metrics.csv")
    assert set(csv["estimator"]) == {"kinematic"}
    assert (out / "report.md").is_file()
    bad = runner.invoke(app, ["run", "--config", str(tiny_study_file), "--estimators",
                              "kinematic,nope", "--out", str(out), "--quiet"])
    assert bad.exit_code == 2 and "nope" in bad.output
    listing = runner.invoke(app, ["list"])
    assert listing.exit_code == 0
    assert re.search(r"ekf", listing.output) and "reference" in listing.output


def test_dask_simulation_equals_the_local_one(tiny_run, tiny_study):
    """Simulating in parts on a Dask cluster gives the very dataset of the local run."""
    from distributed import LocalCluster

    from study.runner import simulate_distributed
    from vehicle.dataset import dataset_hash, load_dataset
    from vehicle.params import load_vehicle
    from vehicle.sensors import load_sensor_spec

    _, _, cache = tiny_run
    local = load_dataset(next(p for p in (cache / "datasets").iterdir() if p.is_dir()))
    done = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        ds = simulate_distributed(tiny_study.scenarios, load_vehicle(tiny_study.vehicle),
                                  load_sensor_spec(tiny_study.sensors),
                                  cluster.scheduler_address, progress=done.append)
    assert sum(done) == 2 and len(done) == 2  # two parts, one run each
    assert dataset_hash(ds) == dataset_hash(local)


def test_dask_simulation_takes_one_truth_vehicle_per_run(tiny_study):
    """Per-run (perturbed) truth vehicles travel with their runs into the parts."""
    from distributed import LocalCluster

    from study.runner import simulate_distributed
    from vehicle.dataset import dataset_hash
    from vehicle.params import load_vehicle
    from vehicle.perturb import Perturbation, perturb
    from vehicle.sensors import load_sensor_spec
    from vehicle.simulate import simulate

    nominal = load_vehicle(tiny_study.vehicle)
    heavy = perturb(nominal, Perturbation(payload_kg=250.0))
    scenarios = list(tiny_study.scenarios)
    vehicles = [heavy, nominal][:len(scenarios)]
    spec = load_sensor_spec(tiny_study.sensors)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        ds = simulate_distributed(scenarios, vehicles, spec, cluster.scheduler_address)
        with pytest.raises(ValueError, match="one VehicleParams per scenario"):
            simulate_distributed(scenarios, vehicles[:1], spec, cluster.scheduler_address)
    assert dataset_hash(ds) == dataset_hash(simulate(scenarios, vehicle=vehicles,
                                                     sensors=spec, workers=1))
    # The payload is in the record: the heavy car's run differs from the nominal one's.
    alone = simulate(scenarios[:1], vehicle=nominal, sensors=spec, workers=1)
    first = ds.samples[ds.samples["run_id"] == 0]
    assert not np.array_equal(first["true_vy"].to_numpy(), alone.samples["true_vy"].to_numpy())


def test_cache_keys_follow_parameters_and_warmup_needs_no_rerun(tiny_study, primed_cache,
                                                                tmp_path):
    import dataclasses

    from study.config import WarmupPolicy

    out = tmp_path / "out"
    first = run_study(tiny_study, out, cache_dir=primed_cache, workers=1)
    assert (first.stats["estimated"], first.stats["cached"]) == (4, 0)
    # another EKF parameter: only the EKF's two cells are redone
    other = dataclasses.replace(tiny_study, estimator_params={"ekf": {"mu_nominal": 0.6}})
    second = run_study(other, out, cache_dir=primed_cache, workers=1)
    assert (second.stats["estimated"], second.stats["cached"]) == (2, 2)
    assert not second.metrics.equals(first.metrics)
    # another warm-up: scoring only, from the cached estimates
    shorter = dataclasses.replace(tiny_study, warmup=WarmupPolicy(exclude_s=0.0))
    third = run_study(shorter, out, cache_dir=primed_cache, workers=1)
    assert (third.stats["estimated"], third.stats["cached"]) == (0, 4)
    n = third.metrics.query("metric == 'n_samples'")["value"]
    assert (n == 801).all()  # 4 s at 200 Hz, every sample scored
