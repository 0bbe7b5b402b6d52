"""Which estimators can run on the channels a log gives, and which are skipped and why."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

from estimators.registry import UnknownEstimatorError, get_class


def required_channels(cls: type) -> tuple[str, ...]:
    """An estimator class's required channels.

    Usually a class attribute; an estimator whose inputs depend on its parameters (the LSTM:
    its checkpoint's channels) declares a property, read here from an instance built with
    the default parameters (``__init__`` only stores them: cheap).
    """
    value = getattr(cls, "required_channels", ())
    if isinstance(value, tuple | list):
        return tuple(value)
    return tuple(cls().required_channels)


def split_runnable(names: Sequence[str], channels: Iterable[str], *, explicit: bool = True,
                   classes: Mapping[str, type] | None = None
                   ) -> tuple[list[str], dict[str, str]]:
    """Split estimator names into those whose required channels are all given and the rest.

    Parameters
    ----------
    names : sequence of str
        Registered estimator names.
    channels : iterable of str
        Sensor channels the logs give.
    explicit : bool
        The names were asked for: one that cannot be imported raises. Otherwise (the default
        list) it is skipped with the reason.
    classes : mapping, optional
        Name -> class, looked up before the registry (estimators without an entry point).

    Returns
    -------
    runnable : list of str
        In the order given.
    skipped : dict
        Estimator name -> why, naming the required channels the logs lack.

    Raises
    ------
    UnknownEstimatorError
        A name is not registered (the message lists the known ones).
    """
    have = set(channels)
    classes = classes or {}
    runnable, skipped = [], {}
    for name in names:
        try:
            cls = classes[name] if name in classes else get_class(name)
            need = required_channels(cls)
        except UnknownEstimatorError:
            raise
        except Exception as exc:  # an optional dependency or a checkpoint missing
            if explicit:
                raise
            skipped[name] = f"cannot be loaded ({type(exc).__name__}: {exc})"
            continue
        missing = [c for c in need if c not in have]
        if missing:
            skipped[name] = f"needs {', '.join(missing)}, which the logs lack"
        else:
            runnable.append(name)
    return runnable, skipped
