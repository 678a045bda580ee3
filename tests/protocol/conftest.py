"""Fixtures that start real processes and always end them."""

from __future__ import annotations

import pytest

from gcs.launch import System


@pytest.fixture
def systems():
    """A list to register started Systems in; every child is stopped after the test."""
    started: list[System] = []
    yield started
    for s in started:
        s.close(grace_s=3.0)
