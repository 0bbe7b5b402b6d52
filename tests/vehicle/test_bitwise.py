"""Open-loop records with the default sensor spec and no faults are bit-for-bit what the shipped
LSTM checkpoints were trained on (issue 10: only the closed-loop DLC records may change).

The hashes were recorded on commit 09a983a (before the DLC driver and the sensor faults) with
``study simulate --grid train-small`` and ``dataset_hash`` of ``simulate(grid("smoke"))``. The
check is bitwise: a different CPU or numpy build may round the simulation differently.
"""

from __future__ import annotations

from vehicle.dataset import dataset_hash
from vehicle.grids import grid
from vehicle.simulate import simulate

SMOKE_HASH = "a9f17b07bb3d3ca33ffb662482e2a5215bd1f542b190bbb37c327cea16d1c016"
TRAIN_SMALL_HASH = "2badc3944f8d272af375e6ba215c1c7735cdc0ea3b5fcb543adabc6ac9644702"


def test_open_loop_grids_are_bit_for_bit_unchanged():
    assert dataset_hash(simulate(grid("smoke"), workers=1)) == SMOKE_HASH
    assert dataset_hash(simulate(grid("train-small"), workers=2)) == TRAIN_SMALL_HASH
