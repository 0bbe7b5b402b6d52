"""An impossible allocation is refused before any work (issue 21): the simulator estimates its
need from the request and compares it with the memory the machine has available."""

from __future__ import annotations

import dataclasses
import time

import pytest

from vehicle import memory
from vehicle.grids import grid
from vehicle.memory import MemoryRefusal
from vehicle.simulate import simulate


def test_a_request_beyond_any_machine_is_refused_at_once():
    """A million ten-minute records (about 100 TiB) started, filled the memory and died."""
    sc = dataclasses.replace(grid("smoke")[0], duration_s=600.0)
    t0 = time.perf_counter()
    with pytest.raises(MemoryRefusal, match=r"^simulate: 1,000,000 runs, 600,000,000 simulated "
                                            r"s \(records up to 600 s\) needs about [\d,.]+ GiB "
                                            r"of memory; this machine has [\d,.]+ [GM]iB "
                                            r"available: fewer or shorter runs"):
        simulate([sc] * 1_000_000, workers=1)
    assert time.perf_counter() - t0 < 30.0  # refused before the first step, not after


def test_the_need_follows_the_request(monkeypatch):
    """What fits runs; the same request on a machine with less memory is refused; a machine
    whose memory cannot be read is not refused."""
    runs = grid("smoke")
    seen: list[float] = []
    real = memory.check_fits
    monkeypatch.setattr("vehicle.simulate.check_fits",
                        lambda need, *a: (seen.append(need), real(need, *a))[1])
    simulate(runs, workers=1)
    need = seen[-1]
    # Two runs of 4 s: a batch of 8 run-seconds plus their samples.
    seconds = sum(s.record_duration_s for s in runs)
    assert need == pytest.approx(seconds * (memory.BATCH_BYTES_PER_RUN_S
                                            + memory.DATASET_BYTES_PER_RUN_S))
    monkeypatch.setattr(memory, "available_bytes", lambda: int(need / 2))
    with pytest.raises(MemoryRefusal, match="needs about .* MiB of memory; this machine has "):
        simulate(runs, workers=1)
    monkeypatch.setattr(memory, "available_bytes", lambda: None)
    memory.check_fits(1e30, "anything", "")


def test_available_memory_is_read():
    avail = memory.available_bytes()
    assert avail is None or 2**26 < avail < 2**50
