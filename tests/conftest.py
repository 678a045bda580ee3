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


@pytest.fixture(scope="session")
def chromium() -> str:
    """Path of Debian's chromium, installed by tests/prereq.sh when absent (CI runs as root)."""
    import shutil
    import subprocess

    exe = shutil.which("chromium")
    if exe is None:
        res = subprocess.run(["bash", str(REPO / "tests" / "prereq.sh")], capture_output=True, text=True,
                             timeout=900)
        assert res.returncode == 0, f"tests/prereq.sh could not install chromium:\n{res.stderr[-2000:]}"
        exe = shutil.which("chromium")
    assert exe is not None, "chromium still missing after tests/prereq.sh"
    return exe


@pytest.fixture
def systems():
    """A list to register started Systems in; every child is stopped after the test."""
    started: list = []  # gcs.station.launch.System
    yield started
    for s in started:
        s.close(grace_s=3.0)
