"""The ``study`` command line."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Compare estimators of vehicle lateral velocity.")
console = Console(stderr=True)


def _progress(quiet: bool) -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=console, disable=quiet)


@app.command()
def simulate(
    grid: str = typer.Option("test", help="Scenario grid: train, test, train-small, test-small."),
    out: Path = typer.Option(..., help="Dataset folder to write (runs.parquet, samples.parquet)."),
    vehicle: str = typer.Option("sedan_d", help="Vehicle preset name or TOML file."),
    sensors: str = typer.Option("default", help="Sensor spec name or TOML file."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Simulate a scenario grid and write the dataset folder of the data contract."""
    from vehicle.config import ConfigError
    from vehicle.dataset import save_dataset
    from vehicle.grids import grid as make_grid
    from vehicle.simulate import simulate as run_sim

    try:
        scenarios = make_grid(grid)
        t0 = time.perf_counter()
        with _progress(quiet) as bar:
            task = bar.add_task(f"simulating {grid}", total=len(scenarios))
            ds = run_sim(scenarios, vehicle=vehicle, sensors=sensors,
                         progress=lambda k: bar.advance(task, k))
        folder = save_dataset(ds, out)
    except ConfigError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    if not quiet:
        console.print(f"{len(ds.runs)} runs, {len(ds.samples)} samples in "
                      f"{time.perf_counter() - t0:.1f} s -> {folder}")


@app.callback()
def main() -> None:
    """Lateral-velocity estimator comparison toolkit."""
