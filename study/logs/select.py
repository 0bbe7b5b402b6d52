"""Which estimators can run on the channels a log gives, and which are skipped and why."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from estimators.registry import get_class


def split_runnable(names: Sequence[str], channels: Iterable[str]
                   ) -> tuple[list[str], dict[str, tuple[str, ...]]]:
    """Split estimator names into those whose required channels are all given and the rest.

    Parameters
    ----------
    names : sequence of str
        Registered estimator names.
    channels : iterable of str
        Sensor channels the logs give.

    Returns
    -------
    runnable : list of str
        In the order given.
    skipped : dict
        Estimator name -> the required channels the logs lack, in the estimator's order.
    """
    have = set(channels)
    runnable, skipped = [], {}
    for name in names:
        need = tuple(getattr(get_class(name), "required_channels", ()))
        missing = tuple(c for c in need if c not in have)
        if missing:
            skipped[name] = missing
        else:
            runnable.append(name)
    return runnable, skipped
