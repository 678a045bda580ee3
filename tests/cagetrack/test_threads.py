"""Every package asks for one BLAS thread before numpy loads, and keeps a value the user set."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = "import {pkg}, os; print(os.environ['OPENBLAS_NUM_THREADS'])"


@pytest.mark.parametrize("pkg", ["cagetrack", "vehicle_agent", "sim_bridge", "gcs"])
def test_importing_a_package_sets_one_blas_thread_unless_the_user_chose(pkg: str) -> None:
    """A fresh interpreter importing the package sees OPENBLAS_NUM_THREADS 1, or the user's own 3 when set."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", PROBE.format(pkg=pkg)], env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "1"
    mine = subprocess.run([sys.executable, "-c", PROBE.format(pkg=pkg)], env={**env, "OPENBLAS_NUM_THREADS": "3"},
                          capture_output=True, text=True, check=True).stdout.strip()
    assert mine == "3"
