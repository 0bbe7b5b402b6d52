"""Where a study's numbers come from: code version, machine, configuration hashes, and what
each estimator says of its origin (the base class's hooks ``info()`` and
``parameter_count()``, read nowhere else)."""

from __future__ import annotations

import numbers
import os
import platform
import subprocess
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

DISTRIBUTION = "lateral-velocity-toolkit"


def package_version() -> str:
    """Installed version of the toolkit (``unknown`` when not installed)."""
    try:
        return version(DISTRIBUTION)
    except PackageNotFoundError:
        return "unknown"


def git_commit(repo: Path | None = None) -> str:
    """``<commit>`` of the source tree, ``+dirty`` if it has uncommitted changes; else unknown."""
    repo = repo or Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=repo, capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def machine() -> dict[str, Any]:
    """Host, OS, CPU and Python of this process."""
    return {"host": platform.node(), "os": platform.platform(),
            "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
            "python": platform.python_version()}


def now_utc() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def estimator_provenance(est: Any) -> dict[str, Any]:
    """What an estimator says about its origin (:meth:`estimators.base.Estimator.info`).

    Returns
    -------
    dict
        The mapping ``info()`` returns; empty when it returns something else;
        ``{"provenance_error": message}`` when it raises (provenance never stops a study).
    """
    hook = getattr(est, "info", None)
    if not callable(hook):
        return {}
    try:
        out = hook()
    except Exception as exc:  # provenance must never stop a study
        return {"provenance_error": f"{type(exc).__name__}: {exc}"}
    return dict(out) if isinstance(out, Mapping) else {}


def parameter_count(est: Any) -> int | None:
    """Learned parameters of an estimator (:meth:`estimators.base.Estimator.parameter_count`),
    ``None`` where it does not apply or the hook fails (e.g. weights not found)."""
    hook = getattr(est, "parameter_count", None)
    try:
        value = hook() if callable(hook) else None
    except Exception:  # noqa: BLE001 - a count is a nicety of the report, never a failure
        return None
    return (int(value) if isinstance(value, numbers.Integral) and not isinstance(value, bool)
            else None)
