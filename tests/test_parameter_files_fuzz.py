"""Every parameter file's keys, fuzzed (issue 21 item 5): a shipped file of each kind with one
value replaced by a drawn one (scaled by a unit slip, negative, huge, not finite, text, a
list) either loads, or is refused with a :class:`~vehicle.config.ConfigError` that names the
key (for a study, its estimators' settings too, as ``study run`` checks them before any
simulation: :class:`~estimators.validation.InvalidParameterError`). Never another exception
(a traceback at the top of a command), never a silent NaN.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from estimators.learned.train import load_config
from estimators.noise import load_noise
from estimators.params import load_single_track
from estimators.validation import InvalidParameterError
from study.campaign_draw import load_campaign
from study.config import load_study
from study.logs.channel_map import load_map
from study.runner import study_estimators
from vehicle.config import ConfigError
from vehicle.params import load_vehicle
from vehicle.sensors import load_sensor_spec

ROOT = Path(__file__).resolve().parents[1]


def _study_and_its_estimators(path: Path) -> None:
    # What `study run` checks before any simulation: the file, then its estimators' settings.
    study_estimators(load_study(path), None)


#: One shipped file per kind, and the loader a command reads it with.
KINDS: dict[str, tuple[Path, Callable[[Path], Any]]] = {
    "estimator vehicle": (ROOT / "estimators/data/vehicles/sedan_d.toml", load_single_track),
    "plant vehicle": (ROOT / "vehicle/data/presets/sedan_d.toml", load_vehicle),
    "sensor spec": (ROOT / "vehicle/data/sensors/faulty.toml", load_sensor_spec),
    "filter noise": (ROOT / "estimators/data/tuning/ekf.toml", load_noise),
    "study": (ROOT / "study/studies/limit.toml", _study_and_its_estimators),
    "campaign": (ROOT / "study/studies/robustness.toml", load_campaign),
    "learned config": (ROOT / "estimators/learned/data/configs/hybrid_ekf.toml", load_config),
    "channel map": (ROOT / "examples/carmaker/map.toml", load_map),
}


def _leaves(data: Any, path: tuple = ()) -> list[tuple]:
    """Paths of the numeric values (numbers, and numbers in lists) of a parsed file."""
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in _leaves(v, (*path, k))]
    if isinstance(data, list):
        return [p for i, v in enumerate(data) for p in _leaves(v, (*path, i))]
    if isinstance(data, int | float) and not isinstance(data, bool):
        return [path]
    return []


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(i) for i in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_value(i)}" for k, i in v.items()) + "}"
    raise TypeError(v)


def to_toml(data: dict, prefix: tuple[str, ...] = ()) -> str:
    """A TOML text of ``data`` (tables as headers, lists of tables as ``[[...]]``)."""
    lines, tables, arrays = [], [], []
    for k, v in data.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(i, dict) for i in v):
            arrays.append((k, v))
        else:
            lines.append(f"{json.dumps(k)} = {_value(v)}")
    out = "\n".join(lines) + "\n"
    for k, v in tables:
        name = ".".join(json.dumps(p) for p in (*prefix, k))
        out += f"\n[{name}]\n" + to_toml(v, (*prefix, k))
    for k, items in arrays:
        name = ".".join(json.dumps(p) for p in (*prefix, k))
        for item in items:
            out += f"\n[[{name}]]\n" + to_toml(item, (*prefix, k))
    return out


def _set(data: Any, path: tuple, value: Any) -> None:
    for p in path[:-1]:
        data = data[p]
    data[path[-1]] = value


MUTATIONS = st.sampled_from(["x1000", "/1000", "negative", "huge", "nan", "inf", "text",
                             "true", "list"])


def _mutated(value: float, how: str) -> Any:
    return {"x1000": value * 1000.0, "/1000": value / 1000.0, "negative": -abs(value) - 1.0,
            "huge": 1e300, "nan": math.nan, "inf": math.inf, "text": "12 m", "true": True,
            "list": [value, value]}[how]


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_the_shipped_file_round_trips(kind, tmp_path):
    """The writer used below reproduces each shipped file: it loads unchanged."""
    path, load = KINDS[kind]
    data = tomllib.loads(path.read_text())
    assert tomllib.loads(to_toml(data)) == data
    copy = tmp_path / path.name
    copy.write_text(to_toml(data))
    load(copy)


@pytest.mark.parametrize("kind", sorted(KINDS))
@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), how=MUTATIONS)
def test_a_bad_value_in_any_key_is_refused_naming_it(kind, data, how, tmp_path):
    path, load = KINDS[kind]
    parsed = tomllib.loads(path.read_text())
    leaf = data.draw(st.sampled_from(_leaves(parsed)), label="key")
    original = parsed
    for p in leaf:
        original = original[p]
    _set(parsed, leaf, _mutated(float(original), how))
    bad = tmp_path / path.name
    bad.write_text(to_toml(parsed))
    key = next(str(p) for p in reversed(leaf) if isinstance(p, str))
    try:
        load(bad)
    except (ConfigError, InvalidParameterError) as exc:
        assert key in str(exc), (leaf, how, str(exc))
    else:
        # Loaded: only a finite number may have been taken (a range check let it through).
        assert how in ("x1000", "/1000", "negative"), (leaf, how)
