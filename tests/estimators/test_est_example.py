"""The README's example estimator ("Writing an estimator") is complete, conforms and is right."""

from __future__ import annotations

import re
import sys
import tomllib
import types
from importlib.metadata import EntryPoint
from pathlib import Path

import numpy as np
import pytest

from estimators.registry import GROUP
from estimators.testing import check_estimator, synthetic_stream
from estimators.validation import InvalidParameterError

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "my_estimator"
MARKER = "<!-- example: examples/my_estimator/my_estimator.py -->"


def _readme_code() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    match = re.search(re.escape(MARKER) + r"\n```python\n(.*?)```", text, flags=re.S)
    assert match, f"README.md lacks the example block after {MARKER}"
    return match.group(1)


@pytest.fixture(scope="module")
def readme_module():
    """The README's code block, executed as an importable module (pickling needs that)."""
    mod = types.ModuleType("readme_example_estimator")
    sys.modules[mod.__name__] = mod
    exec(compile(_readme_code(), "README.md", "exec"), mod.__dict__)  # noqa: S102
    yield mod
    del sys.modules[mod.__name__]


def test_readme_block_is_the_example_file():
    assert _readme_code() == (EXAMPLE / "my_estimator.py").read_text(encoding="utf-8")


def test_readme_example_passes_check_estimator(readme_module):
    check_estimator(readme_module.LeakyIntegrator())
    check_estimator(readme_module.LeakyIntegrator(time_constant_s=0.3))


def test_example_entry_point_resolves_to_the_class(monkeypatch):
    meta = tomllib.loads((EXAMPLE / "pyproject.toml").read_text(encoding="utf-8"))
    target = meta["project"]["entry-points"][GROUP]["leaky"]
    monkeypatch.syspath_prepend(str(EXAMPLE))
    cls = EntryPoint("leaky", target, GROUP).load()
    assert cls.__name__ == "LeakyIntegrator" and cls.__module__ == "my_estimator"


def test_leak_settles_an_ay_offset_at_offset_times_tau(readme_module):
    # ay = b, r = 0: dvy/dt = b - vy/tau, vy(0) = 0 -> vy = b tau (1 - exp(-t/tau)), and the
    # exact discretisation makes this hold to rounding at every sample.
    b, tau = 0.1, 0.5
    stream = synthetic_stream(duration_s=3.0, steer_amplitude_rad=0.0).assign(ay=b, yaw_rate=0.0)
    out = readme_module.LeakyIntegrator(time_constant_s=tau).run(stream)
    t = out["t"].to_numpy()
    np.testing.assert_allclose(out["vy"].to_numpy(), b * tau * (1 - np.exp(-t / tau)),
                               rtol=0, atol=1e-12)


def test_readme_example_rejects_a_bad_time_constant(readme_module):
    with pytest.raises(InvalidParameterError, match="^LeakyIntegrator: parameter "
                                                    "'time_constant_s' must be a float in"):
        readme_module.LeakyIntegrator(time_constant_s=-1).reset()
