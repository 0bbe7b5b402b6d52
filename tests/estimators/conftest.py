"""Shared fixtures for the estimator tests."""

from __future__ import annotations

import pytest

from estimators.testing import synthetic_stream


@pytest.fixture(scope="session")
def nominal():
    """A 3 s synthetic stream with truth (15 m/s, sinusoidal steering)."""
    return synthetic_stream(with_truth=True)
