"""Memory a job will need, checked before the work starts.

A request that cannot fit (a million ten-minute records, a sensor rate of a gigahertz) used to
start, fill the memory and die, or be killed by the system, after minutes of work. The jobs
that allocate in proportion to what they are asked (the simulator: its batches and its
dataset) estimate their need from the request with the costs per simulated second measured by
``benchmarks/bench_memory.py`` and refuse a need beyond the memory the machine has available,
in one line, before any work.
"""

from __future__ import annotations

import os

from vehicle.config import ConfigError

#: Working memory of a simulated batch per run and simulated second at the 1 ms step [bytes]
#: (the ideal signals and the truth at 1 kHz): 0.061 MB measured (J-turns, 2026-12-20,
#: ``benchmarks/results/bench_memory.json``), with a margin of 1.6x.
BATCH_BYTES_PER_RUN_S = 0.1e6
#: Memory of a dataset's samples per run and simulated second at 200 Hz [bytes] (the columns,
#: the frame, the copy of the concatenation): 0.097 MB measured, with a margin of 1.5x.
DATASET_BYTES_PER_RUN_S = 0.15e6


class MemoryRefusal(ConfigError):
    """A job whose estimated memory need exceeds what the machine has available."""


def available_bytes() -> int | None:
    """Memory available to a new job now [bytes]: ``MemAvailable`` of ``/proc/meminfo``, else
    the free physical pages; ``None`` where neither can be read."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def check_fits(need_bytes: float, what: str, hint: str) -> None:
    """Refuse a job whose need exceeds the available memory.

    Parameters
    ----------
    need_bytes : float
        The job's estimated peak need [bytes].
    what : str
        The job, for the message (e.g. ``"simulate: 1,000,000 runs of up to 600 s"``).
    hint : str
        What the user can change.

    Raises
    ------
    MemoryRefusal
        ``need_bytes`` exceeds :func:`available_bytes` (never when that is unknown).
    """
    avail = available_bytes()
    if avail is not None and need_bytes > avail:
        raise MemoryRefusal(f"{what} needs about {_gib(need_bytes)} of memory; this machine has "
                            f"{_gib(avail)} available: {hint}")


def _gib(n: float) -> str:
    return f"{n / 2**30:,.1f} GiB" if n >= 2**28 else f"{n / 2**20:,.0f} MiB"
