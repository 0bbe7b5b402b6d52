"""Errors and warnings of log import; every message names the file (and column) it is about."""

from __future__ import annotations

from dataclasses import dataclass


class LogError(ValueError):
    """A log file cannot be imported: unreadable, empty, wrong format, missing column."""


@dataclass(frozen=True)
class LogWarning:
    """A plausibility finding on import: the log is used, but the report must say this.

    Parameters
    ----------
    file : str
        The log file.
    channel : str
        Contract channel (or ``"t"``) the finding is about; ``""`` for the whole file.
    column : str
        Source column(s) in the file, as the map names them.
    problem : str
        What was found and what was done about it.
    """

    file: str
    channel: str
    column: str
    problem: str

    def __str__(self) -> str:
        where = f" {self.channel}" if self.channel else ""
        col = f" (column {self.column})" if self.column else ""
        sep = ":" if where or col else ""
        return f"{self.file}:{where}{col}{sep} {self.problem}"
