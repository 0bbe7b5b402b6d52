"""The ``study`` command line."""

from __future__ import annotations

import time
from pathlib import Path

import click
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.text import Text
from typer.core import TyperGroup

from estimators.lstm.checkpoint import CheckpointError
from estimators.lstm.config import TrainConfig
from estimators.registry import UnknownEstimatorError, available, get_class
from study import config as study_config
from study import training
from study.campaign import is_campaign_file, load_campaign, run_campaign
from study.config import DEFAULT_STUDY, available_studies, study_path
from study.logs import LogError
from study.logs.run import run_logs
from study.outdir import OutDirLock, check_out_dir, check_out_file
from study.progress import RichProgress
from study.provenance import parameter_count
from study.report import write_report
from study.runner import run_study
from study.tasks import check_estimator_names, check_workers, parse_estimator_names
from vehicle import simulate as vehicle_simulate
from vehicle.config import ConfigError
from vehicle.dataset import save_dataset
from vehicle.errors import debug_from_env, error_line
from vehicle.grids import grid as make_grid


class _Commands(TyperGroup):
    """The command group: any error a command raises is printed as one line (status 2).

    A bad option value (click's usage error) is one line too. ``study --debug ...`` (or
    ``STUDY_DEBUG=1``) lets the exception through with its traceback.
    """

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.Abort, typer.Exit, typer.Abort):
            raise
        except click.UsageError as exc:
            if ctx.params.get("debug") or debug_from_env():
                raise
            sub = exc.ctx.command_path if exc.ctx is not None else ctx.command_path
            raise fail(f"{exc.format_message()} (see {sub} --help)") from None
        except click.ClickException:
            raise
        except Exception as exc:
            if ctx.params.get("debug") or debug_from_env():
                raise
            raise fail(error_line(exc)) from None


# Messages and help print literally: a bracketed text such as "[[segments]]" or
# "[samples at 200 Hz]" is content, not rich markup.
app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  cls=_Commands, help="Compare estimators of vehicle lateral velocity.")
console = Console(stderr=True)


def _say(kind: str, message: object, style: str) -> None:
    """Print ``kind: message`` with only the label styled; the message is never markup."""
    console.print(Text.assemble((f"{kind}:", style), " ", str(message)), highlight=False,
                  soft_wrap=True)  # one line, whatever the terminal width


def fail(message: object) -> typer.Exit:
    """Print a one-line error; return the exit to raise (status 2)."""
    _say("error", message, "red")
    return typer.Exit(2)


def warn(message: object) -> None:
    """Print a one-line warning."""
    _say("warning", message, "yellow")


def _progress(quiet: bool) -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=console, disable=quiet)


@app.command()
def simulate(
    grid: str = typer.Option("test", help="Scenario grid: train, test, train-small, test-small."),
    out: Path = typer.Option(..., help="Dataset folder to write (runs.parquet, samples.parquet); "
                             "new, empty, or a dataset folder written before."),
    vehicle: str = typer.Option("sedan_d", help="Vehicle preset name or TOML file."),
    sensors: str = typer.Option("default", help="Sensor spec name or TOML file."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Simulate a scenario grid and write the dataset folder of the data contract."""

    try:
        scenarios = make_grid(grid)
        # Refused before the simulation: a file, a folder of someone else's, no write access.
        check_out_dir(out, "dataset")
        t0 = time.perf_counter()
        with _progress(quiet) as bar:
            task = bar.add_task(f"simulating {grid}", total=len(scenarios))
            ds = vehicle_simulate.simulate(scenarios, vehicle=vehicle, sensors=sensors,
                                           progress=lambda k: bar.advance(task, k))
        ds.attrs["grid"] = grid  # the generator a training-data fingerprint records
        # Again just before the write: something may have appeared there meanwhile. (Two
        # simulations into one folder need no lock: the dataset is renamed into place whole.)
        check_out_dir(out, "dataset")
        folder = save_dataset(ds, out)
    except ConfigError as exc:
        raise fail(exc) from None
    if not quiet:
        console.print(f"{len(ds.runs)} runs, {len(ds.samples)} samples in "
                      f"{time.perf_counter() - t0:.1f} s -> {folder}", highlight=False)


#: Default output folder of runs on logs (``study run --log`` and its alias ``run-log``).
#: Default output root: git-ignored, so a fresh clone's `study run` leaves the checkout clean
#: on any machine (the committed reports under reports/ are regenerated with an explicit
#: --out; the last bits of a simulation may differ between CPUs and numpy builds).
DEFAULT_OUT = Path("out")
LOG_OUT = DEFAULT_OUT / "logs"


@app.command("run")
def run_cmd(
    estimators: str = typer.Option(None, help="Comma list, e.g. ekf,ukf,lstm (default: the "
                                   "study's list, else every registered one that can run)."),
    study: str = typer.Option(None, help="Shipped study name (see `study list`; default: "
                              "reference)."),
    config: Path = typer.Option(None, help="Study TOML file (instead of --study)."),
    out: Path = typer.Option(None, help="Output folder, new, empty or written by a run before "
                             "(default: out/<study name>, with --log out/logs; the committed "
                             "reports: --out reports/<study name>)."),
    scheduler: str = typer.Option(None, help="Dask scheduler address: run the estimation on "
                                  "that cluster instead of local processes."),
    workers: int = typer.Option(None, help="Local worker processes, >= 1 (default: CPU "
                                "cores)."),
    cache: Path = typer.Option(None, help="Cache folder (default: OUT/.cache)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars or summary."),
    log: list[Path] = typer.Option(None, "--log", help="Run on this vehicle log instead of a "
                                   "study (CSV, Parquet, MAT, MDF4, ROS bag; repeat for "
                                   "several)."),
    map_file: Path = typer.Option(None, "--map", help="Channel map TOML of the --log files."),
    vehicle: str = typer.Option(None, help="With --log: the logged vehicle, preset or TOML "
                                "(default sedan_d, with a warning)."),
    estimator_vehicle: str = typer.Option(None, help="With --log: the single-track vehicle "
                                          "file the model-based estimators get (default: "
                                          "derived from --vehicle, with a note)."),
    min_speed_kmh: float = typer.Option(None, help="With --log: samples below this speed are "
                                        "not scored, in km/h (default 5)."),
) -> None:
    """Run a study: simulate (cached), run the estimators, write metrics and report.md.

    With --log: import the logs through --map instead.
    """

    try:
        # A study's variants are known once it is loaded (below); a log run has none.
        names = None if estimators is None else parse_estimator_names(
            estimators, known=bool(log))
        check_workers(workers)
    except ConfigError as exc:
        raise fail(exc) from None
    if log:
        if study is not None or config is not None:
            raise fail("give --log or a study (--study/--config), not both")
        if cache is not None:
            raise fail("--cache goes with a study or a campaign; a run on logs keeps no cache "
                       "(its estimates are recomputed each time)")
        run_logs_cli(log, map_file, vehicle, names, out or LOG_OUT, workers, quiet,
                     estimator_vehicle=estimator_vehicle, min_speed_kmh=min_speed_kmh)
        return
    if estimator_vehicle is not None or min_speed_kmh is not None:
        raise fail("--estimator-vehicle and --min-speed-kmh go with --log; a study file sets "
                   "estimator_vehicle and [scoring] min_speed_kmh")
    if study is not None and config is not None:
        raise fail("give --study or --config, not both")
    t0 = time.perf_counter()

    if config is not None and Path(config).is_dir():
        raise fail(f"--config: {config} is a folder; expected a study or campaign TOML file")
    try:
        path = Path(config) if config is not None else study_path(study or DEFAULT_STUDY)
    except ConfigError as exc:
        raise fail(exc) from None
    if is_campaign_file(path):
        _run_campaign_cli(path, names, out, workers, scheduler, cache, quiet)
        return
    try:
        # Through the module: a test may replace the loader.
        spec = study_config.load_study(config if config is not None else (study or DEFAULT_STUDY))
        if names is not None:
            check_estimator_names(names, "--estimators", extra=spec.estimator_variants)
        folder = out if out is not None else DEFAULT_OUT / spec.name
        with OutDirLock(folder, kind="study"), _progress(quiet) as bar:
            hook = RichProgress(bar)
            result = run_study(spec, folder, estimators=names, cache_dir=cache,
                               workers=workers, scheduler=scheduler, progress=hook)
            report = write_report(result, folder, progress=hook, workers=workers)
    except ConfigError as exc:
        raise fail(exc) from None
    for line in result.stats.get("cache_invalid", []):
        warn(f"cache: {line}")
    if not quiet:
        st = result.stats
        console.print(f"{len(result.cells)} cells x {len(result.estimators)} estimators "
                      f"({st['estimated']} run, {st['cached']} cached, simulation "
                      f"{'run' if st['simulated'] else 'cached'}) in "
                      f"{time.perf_counter() - t0:.1f} s -> {report}", highlight=False)
        for _, f in result.failures.iterrows():
            _say("failed", f"{f['estimator']} in {f['cell']}: {f['error']}", "yellow")


def _run_campaign_cli(path: Path, names, out: Path | None, workers: int | None,
                      scheduler: str | None, cache: Path | None, quiet: bool) -> None:
    """``study run`` on a campaign file (a ``[campaign]`` table): :mod:`study.campaign`."""

    t0 = time.perf_counter()
    try:
        campaign = load_campaign(path)
        folder = out if out is not None else DEFAULT_OUT / campaign.name
        with _progress(quiet) as bar:
            result = run_campaign(campaign, folder, estimators=names, workers=workers,
                                  scheduler=scheduler, cache_dir=cache,
                                  progress=RichProgress(bar))
    except ConfigError as exc:
        raise fail(exc) from None
    if not quiet:
        st = result.stats
        console.print(f"{st['n_records']} records ({st['simulated']} simulated) in "
                      f"{time.perf_counter() - t0:.1f} s -> {folder / 'report.md'}",
                      highlight=False)


@app.command("list")
def list_cmd() -> None:
    """List the registered estimators and the shipped studies."""
    from rich.table import Table


    out = Console()
    t = Table(title="estimators")
    for col in ("name", "description", "required channels", "parameters"):
        t.add_column(col)
    for name in available():
        try:
            cls = get_class(name)
        except Exception as exc:  # e.g. an optional dependency is missing
            t.add_row(name, f"(cannot be loaded: {type(exc).__name__}: {exc})", "", "")
            continue
        doc = (cls.__doc__ or "").strip().replace("``", "").splitlines()
        try:  # from an instance: channels may depend on the parameters (a checkpoint's inputs)
            est = cls()
            channels = ", ".join(est.required_channels)
            n_par = parameter_count(est)
        except Exception as exc:  # e.g. a learned estimator without its weights
            channels = f"(unknown: {type(exc).__name__}: {exc})"
            n_par = None
        t.add_row(name, doc[0] if doc else "", channels, "" if n_par is None else f"{n_par:,}")
    out.print(t)
    s = Table(title="studies")
    for col in ("name", "cells", "description"):
        s.add_column(col)

    for name in available_studies():
        if is_campaign_file(study_path(name)):
            camp = load_campaign(study_path(name))
            s.add_row(name, f"{camp.spec.n_records} records (campaign)", camp.description)
            continue
        st = study_config.load_study(name)
        s.add_row(name, str(len(st.cells)), st.description)
    out.print(s)


@app.callback()
def main(debug: bool = typer.Option(False, "--debug", help="Show the traceback of an error "
                                    "instead of its one-line message.")) -> None:
    """Lateral-velocity estimator comparison toolkit."""


@app.command("run-log")
def run_log(
    log: list[Path] = typer.Option(..., "--log", help="Log file (CSV, Parquet, MAT, MDF4, "
                                   "ROS bag); repeat for several (one report)."),
    map_file: Path = typer.Option(..., "--map", help="Channel map TOML (see examples/)."),
    vehicle: str = typer.Option(None, help="The logged vehicle: preset name or TOML file "
                                "(default: sedan_d, with a warning in the report)."),
    estimators: str = typer.Option(None, help="Comma-separated names (default: every one that "
                                   "can run on the log's channels)."),
    out: Path = typer.Option(LOG_OUT, help="Output folder (metrics, report), new, empty or "
                             "written by a run before."),
    workers: int = typer.Option(None, help="Worker processes, >= 1 (default: CPU cores)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No summary table."),
    estimator_vehicle: str = typer.Option(None, help="The single-track vehicle file the "
                                          "model-based estimators get (default: derived "
                                          "from --vehicle, with a note)."),
    min_speed_kmh: float = typer.Option(None, help="Samples below this speed are not scored, "
                                        "in km/h (default 5)."),
) -> None:
    """Alias of `study run --log ...` (same options, same defaults)."""
    run_cmd(estimators=estimators, study=None, config=None, out=out, scheduler=None,
            workers=workers, cache=None, quiet=quiet, log=log, map_file=map_file,
            vehicle=vehicle, estimator_vehicle=estimator_vehicle, min_speed_kmh=min_speed_kmh)


def run_logs_cli(log: list[Path], map_file: Path | None, vehicle: str | None,
                 names: list[str] | None, out: Path, workers: int | None, quiet: bool, *,
                 estimator_vehicle: str | None = None,
                 min_speed_kmh: float | None = None) -> None:
    """The log path of the CLI (``study run --log``, alias ``study run-log``)."""
    from rich.table import Table


    if map_file is None:
        raise fail("--log needs --map (the channel map TOML)")
    try:
        with OutDirLock(out, kind="logs"):
            res = run_logs(log, map_file, out, vehicle=vehicle, estimators=names,
                           workers=workers, estimator_vehicle=estimator_vehicle,
                           min_speed_kmh=min_speed_kmh)
    except (ConfigError, LogError, UnknownEstimatorError) as exc:
        raise fail(exc) from None
    for w in res.warnings:
        warn(w)
    for name, why in res.skipped.items():
        console.print(f"skipped {name}: {why}", highlight=False, markup=False)
    if not quiet:
        rmse = res.table("rmse_vy")
        table = Table(title=Text("RMSE of vy [m/s]"))
        table.add_column("log / segment")
        for est in rmse.columns:
            table.add_column(Text(str(est)), justify="right")
        for cell, row in rmse.iterrows():
            table.add_row(Text(str(cell)), *("n/a" if v != v else f"{v:.4f}" for v in row))
        Console().print(table)
    console.print(f"report: {res.report}", highlight=False, markup=False)


@app.command()
def train(
    data: list[Path] = typer.Option(..., help="Training dataset folder (from `study simulate` "
                                    "or `python -m study.training_data`); repeat --data to "
                                    "join several (learned window estimators only)."),
    out: Path = typer.Option(..., help="Checkpoint to write: OUT.safetensors + OUT.json."),
    learned: str = typer.Option(None, "--learned", help="Train a learned window estimator "
                                "instead of the LSTM: a configuration name of "
                                "estimators/learned/data/configs (hybrid, hybrid_ekf, ffn, "
                                "portable, gru, tcn, tdnn) or a TOML file. The LSTM options "
                                "below are then not used."),
    budget_s: float = typer.Option(None, help="--learned: training-time cap per member [s] "
                                   "(default: the configuration's)."),
    members: int = typer.Option(None, help="--learned: ensemble members (default: the "
                                "configuration's)."),
    channels: str = typer.Option("reference", help="reference (12), basic (5) or a comma list."),
    seq_len: int = typer.Option(5, help="Window length [samples at 200 Hz]."),
    hidden_size: int = typer.Option(128, help="LSTM units."),
    dense_size: int = typer.Option(64, help="Units of the ReLU dense layer."),
    batch_size: int = typer.Option(32, help="Windows per gradient step."),
    patience: int = typer.Option(5, help="Early-stopping patience [epochs]."),
    max_epochs: int = typer.Option(100, help="Cap on the early-stopping phase [epochs]."),
    split: str = typer.Option("random", help="random (reference) or run (whole runs held out)."),
    retrain: bool = typer.Option(True, help="Retrain on training + validation afterwards."),
    seed: int = typer.Option(0, help="Seed of initialisation, split and shuffles."),
    stride: int = typer.Option(1, help="Use every STRIDE-th training/validation window "
                               "(1: all, the reference)."),
    device: str = typer.Option("auto", help="auto (CUDA when present), cpu, cuda, ..."),
    threads: int = typer.Option(0, help="torch CPU threads (0: torch's default)."),
    work_dir: Path = typer.Option(None, help="Per-epoch state for resuming [default OUT.work]."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Train an LSTM estimator by the reference protocol, or with --learned a learned window
    estimator by the run-level protocol; resumes from WORK_DIR if present."""
    import shlex

    if learned is not None:
        _train_learned(data, out, learned, budget_s=budget_s, members=members,
                       max_epochs=None if max_epochs == 100 else max_epochs, seed=seed,
                       threads=threads, work_dir=work_dir, quiet=quiet)
        return
    if len(data) != 1:
        raise fail(f"data: the LSTM trains on one dataset folder, got {len(data)}")
    data = data[0]

    from rich.progress import TimeRemainingColumn

    from estimators.lstm.train import Hooks, TrainingError

    try:
        import torch
    except ImportError:
        raise fail("training needs the torch extra "
                   "(pip install 'lateral-velocity-toolkit[torch]')") from None
    if threads > 0:
        torch.set_num_threads(threads)
    try:
        config = TrainConfig(channels=channels, seq_len=seq_len, hidden_size=hidden_size,
                             dense_size=dense_size, batch_size=batch_size, patience=patience,
                             max_epochs=max_epochs, split=split, retrain=retrain, seed=seed,
                             stride=stride)
    except ValueError as exc:
        raise fail(exc) from None
    # The command that reproduces this run, from the values actually used.
    command = " ".join(["study train", *(
        f"--{k.replace('_', '-')} {shlex.quote(str(v))}" for k, v in (
            ("data", data), ("out", out), ("channels", channels), ("seq_len", seq_len),
            ("hidden_size", hidden_size), ("dense_size", dense_size),
            ("batch_size", batch_size), ("patience", patience), ("max_epochs", max_epochs),
            ("split", split), ("seed", seed), ("stride", stride), ("device", device),
            ("threads", threads))),
        "--retrain" if retrain else "--no-retrain"])
    bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[losses]}"), TimeElapsedColumn(),
                   TimeRemainingColumn(), console=console, disable=quiet)
    tasks: dict[str, int] = {}
    last = {"losses": ""}

    def epoch_start(phase: str, epoch: int, n_max: int, n_batches: int) -> None:
        tasks["cur"] = bar.add_task(f"{phase} epoch {epoch}/{n_max}", total=n_batches,
                                    losses=last["losses"])

    def batches(n: int) -> None:
        bar.advance(tasks["cur"], n)

    def epoch_end(rec: dict) -> None:
        last["losses"] = f"train {rec['train_loss']:.4g} val {rec['val_loss']:.4g} (m/s)^2"
        bar.update(tasks["cur"], losses=last["losses"], visible=True)
        bar.stop_task(tasks["cur"])
        if quiet:
            console.print(f"{rec['phase']} epoch {rec['epoch']}: {last['losses']}, "
                          f"{rec['seconds']:.0f} s", highlight=False)

    try:
        with bar:
            path, meta = training.train_checkpoint(
                data, out, config, command=command, device=device, work_dir=work_dir,
                hooks=Hooks(epoch_start, batches, epoch_end))
    except (TrainingError, ValueError, FileNotFoundError) as exc:
        raise fail(exc) from None
    losses = meta["losses"]
    console.print(f"{path}: train {losses['train']:.4g}, validation {losses['validation']:.4g}, "
                  f"test {losses['test']:.4g} (m/s)^2; test RMSE {meta['test_rmse_m_s']:.4f} m/s; "
                  f"epochs {meta['epochs']}", highlight=False)


def _train_learned(data: list[Path], out: Path, learned: str, *, budget_s: float | None,
                   members: int | None, max_epochs: int | None, seed: int, threads: int,
                   work_dir: Path | None, quiet: bool) -> None:
    """``study train --learned NAME``: one learned window estimator, one torch thread unless
    told otherwise."""
    import shlex


    try:
        import torch
    except ImportError:
        raise fail("training needs the torch extra "
                   "(pip install 'lateral-velocity-toolkit[torch]')") from None
    torch.set_num_threads(threads if threads > 0 else 1)
    overrides = {"budget_s": budget_s, "members": members, "max_epochs": max_epochs,
                 "seed": seed}
    # The command that reproduces this run, from the values actually used.
    parts = ["study train", "--learned", shlex.quote(learned),
             *(f"--data {shlex.quote(str(d))}" for d in data), f"--out {shlex.quote(str(out))}",
             f"--seed {seed}"]
    parts += [f"--budget-s {budget_s:g}"] if budget_s is not None else []
    parts += [f"--members {members}"] if members is not None else []
    parts += [f"--max-epochs {max_epochs}"] if max_epochs is not None else []
    command = " ".join(parts)
    log = None if quiet else (lambda m: console.print(m, highlight=False, markup=False))
    try:
        path, meta = training.train_learned_checkpoint(data, out, learned, command=command,
                                              work_dir=work_dir, overrides=overrides, log=log)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        raise fail(exc) from None
    t = meta["test"]
    console.print(f"{path}: epochs {meta['epochs']['run']} (stopped by "
                  f"{meta['epochs']['stopped_by']}), held-out runs: vy RMSE "
                  f"{t['rmse_m_s']:.4f} m/s, NEES {t['nees']:.2f}", highlight=False,
                  markup=False)


@app.command()
def export(
    name: str = typer.Argument(..., help="onnx: a learned estimator (lstm, lstm5, hybrid, "
                               "hybrid_ekf, ffn, portable, tdnn, gru, tcn) or the path of a "
                               "checkpoint; c: a classical estimator (kinematic, luenberger, "
                               "sliding_mode, ekf, ukf, linear_kf, ekf_mu) or a variant of the "
                               "study."),
    format: str = typer.Option("onnx", "--format", help="Export format: onnx (a learned "
                               "network) or c (a classical estimator's one-sample step, C99)."),
    out: Path = typer.Option(..., help="onnx: file to write (an existing file only with "
                             "--force); c: folder, new, empty or a C export written before."),
    force: bool = typer.Option(False, "--force", help="onnx: replace an existing OUT."),
    study: str = typer.Option(None, help="c: the shipped study whose estimator settings apply "
                              "(default: reference)."),
    config: Path = typer.Option(None, help="c: study TOML file (instead of --study)."),
    estimator_vehicle: str = typer.Option(None, help="c: the single-track vehicle file the "
                                          "estimator gets (default: the study's "
                                          "estimator_vehicle)."),
) -> None:
    """Export a learned estimator's network (onnx: raw SI window in, vy [m/s] out; a hybrid's
    physics estimate is an input), or a classical estimator's step as standalone C99 (c:
    sources, header, driver, README)."""

    if format == "c":
        _export_c(name, out, study, config, estimator_vehicle, force)
        return
    if format != "onnx":
        raise fail(f"format {format!r} unknown; known formats: onnx, c")
    if study is not None or config is not None or estimator_vehicle is not None:
        raise fail("--study, --config and --estimator-vehicle go with --format c")
    check_out_file(out, force=force)
    try:
        from estimators.learned.checkpoint import LearnedCheckpointError
        from estimators.onnx_export import OnnxExportError, export_onnx
    except ImportError as exc:
        raise fail(f"export needs the torch extra ({exc})") from None
    try:
        path = export_onnx(name, out)
    except (CheckpointError, LearnedCheckpointError, OnnxExportError) as exc:
        raise fail(exc) from None
    except ImportError as exc:  # torch / onnx are imported by the exporter of the kind
        raise fail(f"export needs the torch extra ({exc})") from None
    console.print(f"{name} -> {path} ({path.stat().st_size / 1024:.0f} KiB)", highlight=False)


def _export_c(name: str, out: Path, study: str | None, config: Path | None,
              estimator_vehicle: str | None, force: bool) -> None:
    """``study export NAME --format c``: :mod:`study.export_c`."""
    from estimators.export_c import ExportError
    from study.export_c import export_c_folder

    if force:
        raise fail("--force goes with --format onnx; a C export folder is rewritten when it "
                   "is new, empty or a C export written before")
    if study is not None and config is not None:
        raise fail("give --study or --config, not both")
    if config is not None and Path(config).is_dir():
        raise fail(f"--config: {config} is a folder; expected a study TOML file")
    try:
        spec = study_config.load_study(config if config is not None else (study or DEFAULT_STUDY))
        folder, export = export_c_folder(name, out, spec, estimator_vehicle)
    except (ConfigError, ExportError) as exc:
        raise fail(exc) from None
    console.print(f"{name} -> {folder} ({', '.join(sorted(export.files))}; step work arrays "
                  f"{export.work_bytes} bytes)", highlight=False, markup=False, soft_wrap=True)


if __name__ == "__main__":  # `python -m study.cli ...` runs the CLI (it did nothing before)
    app()
