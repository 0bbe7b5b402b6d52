"""Shared fixtures for the estimator tests."""

from __future__ import annotations

import pytest

from estimators.testing import synthetic_stream


@pytest.fixture(scope="session")
def nominal():
    """A 3 s synthetic stream with truth (15 m/s, sinusoidal steering)."""
    return synthetic_stream(with_truth=True)


@pytest.fixture(scope="module")
def torch_one_thread():
    """Torch on one thread for the module (other jobs share this machine's two cores; more torch
    threads only fight over them). Skips without torch."""
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
