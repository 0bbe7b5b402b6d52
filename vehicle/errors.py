"""Errors at the top of every command: one line, a traceback only when asked for (``--debug``).

The ``study`` command line (:mod:`study.cli`) and every ``python -m`` entry point (``study.*``,
``estimators.tuning``, ``estimators.learned.*``) print any error that reaches them as one
``error: ...`` line and exit with status 2. An error
of the toolkit's own (a :class:`vehicle.config.ConfigError`, a ``LogError``, a
``TrainingError``, ...) already names the field, the expected range and the value, so its
message is printed as it is; any other error (a bug, or a library's message) is printed with
its type and a pointer to ``--debug``. ``--debug`` (or ``STUDY_DEBUG=1`` in the environment)
lets the exception through with its traceback. A bad argument is one line too: the entry
points parse with :class:`ArgumentParser`, whose errors are :class:`UsageError`.

The module lives in ``vehicle``, the lowest layer, so that the estimators' entry points share
it without importing ``study``.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable
from typing import Any

#: Packages whose exceptions carry messages written for the user.
OWN_PACKAGES = ("study", "estimators", "vehicle")
#: The environment variable that, set to a non-empty value, shows tracebacks.
DEBUG_ENV = "STUDY_DEBUG"


class UsageError(ValueError):
    """A command line that the entry point's parser refuses (unknown option, missing value)."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors raise :class:`UsageError` instead of printing
    the usage and exiting: :func:`guarded_main` prints them as one line."""

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def debug_from_env() -> bool:
    """Whether ``STUDY_DEBUG`` asks for tracebacks."""
    return os.environ.get(DEBUG_ENV, "") not in ("", "0")


def _is_own(exc: BaseException) -> bool:
    return type(exc).__module__.split(".")[0] in OWN_PACKAGES


def error_line(exc: BaseException) -> str:
    """The one-line message of ``exc`` (without the ``error:`` label).

    A ``KeyError``'s message is shown without the quotes ``str`` adds; several lines are
    joined with ``"; "``; an exception that is not the toolkit's own is prefixed with its type
    and followed by a pointer to ``--debug``.
    """
    if isinstance(exc, KeyError) and len(exc.args) == 1 and isinstance(exc.args[0], str):
        text = exc.args[0]
    else:
        text = str(exc)
    text = "; ".join(line.strip() for line in text.splitlines() if line.strip())
    if _is_own(exc):
        return text or type(exc).__name__
    return (f"{type(exc).__name__}: {text}" if text else type(exc).__name__) + \
        " (run with --debug for the traceback)"


def guarded_main(main: Callable[[list[str]], Any]) -> Callable[[list[str] | None], Any]:
    """Wrap a ``python -m`` entry point ``main(argv)``: errors as one line, status 2.

    ``--debug`` anywhere in the arguments (removed before ``main`` sees them) or
    ``STUDY_DEBUG=1`` lets the exception through with its traceback.
    """

    @functools.wraps(main)
    def wrapper(argv: list[str] | None = None) -> Any:
        args = list(sys.argv[1:] if argv is None else argv)
        debug = "--debug" in args or debug_from_env()
        args = [a for a in args if a != "--debug"]
        try:
            return main(args)
        except Exception as exc:
            if debug:
                raise
            print(f"error: {error_line(exc)}", file=sys.stderr)
            return 2

    return wrapper
