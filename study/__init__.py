"""Study layer: scenario grids, datasets and cache, runner, metrics, reports, command line."""
