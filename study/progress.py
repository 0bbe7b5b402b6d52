"""Rich progress bars for the runner's stages (simulate, estimate, report)."""

from __future__ import annotations

from rich.progress import Progress

LABELS = {"simulate": "simulating", "estimate": "estimating", "report": "writing report"}


class RichProgress:
    """A :class:`study.runner.ProgressHook` on a :class:`rich.progress.Progress` (one bar a stage).

    Parameters
    ----------
    bar : rich.progress.Progress
        A started progress display.
    """

    def __init__(self, bar: Progress) -> None:
        self.bar = bar
        self.tasks: dict[str, int] = {}

    def start(self, stage: str, total: int) -> None:
        self.tasks[stage] = self.bar.add_task(LABELS.get(stage, stage), total=total)

    def advance(self, stage: str, n: int = 1) -> None:
        if stage in self.tasks:
            self.bar.advance(self.tasks[stage], n)
