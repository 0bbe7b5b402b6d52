"""The dataset the shipped filter noise files are tuned on (``estimators/data/tuning``).

``python -m study.tuning_data DIR`` simulates 55 of the 440 runs of the reference J-turn
training grid (``numpy.random.default_rng(0).choice(440, 55, replace=False)``, sorted) with
the ``sedan_d`` plant and the default sensors, and saves it as a dataset folder for
``python -m estimators.tuning DIR ...`` (which may not import the simulator itself).
"""

from __future__ import annotations

import numpy as np

from study.outdir import check_out_dir
from vehicle.dataset import save_dataset
from vehicle.errors import ArgumentParser, guarded_main
from vehicle.grids import grid
from vehicle.simulate import simulate

N_RUNS = 55
SEED = 0


def tuning_scenarios() -> list:
    """The training-grid runs used for tuning, in grid order."""
    sc = grid("train")
    idx = np.sort(np.random.default_rng(SEED).choice(len(sc), N_RUNS, replace=False))
    return [sc[i] for i in idx]


@guarded_main
def main(argv: list[str] | None = None) -> int:
    ap = ArgumentParser(prog="python -m study.tuning_data",
                        description=__doc__.splitlines()[0])
    ap.add_argument("out", help="dataset folder to write (new or empty)")
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args(argv)
    out = check_out_dir(args.out, "dataset")
    save_dataset(simulate(tuning_scenarios(), vehicle="sedan_d", workers=args.workers), out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
