"""Shared fixtures: the thesis's printed numbers."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_REFERENCE = REPO.parent / "shared" / "reference" / "aries_thesis.toml"
VENDORED_REFERENCE = Path(__file__).resolve().parent / "reference" / "aries_thesis.toml"


def reference_path() -> Path:
    """The project's shared reference file, else the copy kept beside the tests."""
    return SHARED_REFERENCE if SHARED_REFERENCE.is_file() else VENDORED_REFERENCE


@pytest.fixture(scope="session")
def thesis() -> dict[str, Any]:
    """The numbers the thesis prints (../shared/reference/aries_thesis.toml)."""
    return tomllib.loads(reference_path().read_text())


def decimals(value: float) -> int:
    """Number of decimals a printed reference number carries (e.g. -0.0361 -> 4)."""
    text = repr(float(value))
    return len(text.split(".")[1]) if "." in text and "e" not in text else 4
