"""The vehicle's own log: every step written, read back by identification, never overwritten."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cagetrack import ident
from cagetrack.errors import CagetrackError
from cagetrack.modes import Mode
from vehicle_agent.context import SensorSample
from vehicle_agent.onboard_log import OnboardLog


def test_rows_read_back_as_a_run_log_with_the_sensor_columns(tmp_path: Path) -> None:
    """What the agent writes, read_run_log returns exactly, as sensor readings."""
    rng = np.random.default_rng(1)
    rows = rng.normal(size=(50, 5))
    path = tmp_path / "sub" / "vehicle.csv"
    log = OnboardLog(path)
    for k, r in enumerate(rows):
        log.write(SensorSample(0.125 * k, 5.0 + r[0], r[1], r[2], r[3]), float(r[4]),
                  Mode.DEPTH_HOLD, 5.0 if k % 2 else None)
    log.close()
    log.close()  # twice is harmless
    run = ident.read_run_log(path)
    assert run.measured
    np.testing.assert_array_equal(run.t_s, 0.125 * np.arange(50))
    np.testing.assert_array_equal(run.depth_m, 5.0 + rows[:, 0])
    np.testing.assert_array_equal(run.pitch_rad, rows[:, 1])
    np.testing.assert_array_equal(run.pitch_rate_rad_s, rows[:, 2])
    np.testing.assert_array_equal(run.depth_rate_m_s, rows[:, 3])
    np.testing.assert_array_equal(run.planes_rad, rows[:, 4])
    lines = path.read_text().splitlines()
    assert lines[1].endswith(",depth_hold,") and lines[2].endswith(",depth_hold,5.0")


def test_an_existing_log_is_refused_and_kept(tmp_path: Path) -> None:
    """Opening a log on an existing file fails with a clear message and leaves the file as it was."""
    path = tmp_path / "vehicle.csv"
    path.write_text("an earlier flight\n")
    with pytest.raises(CagetrackError, match="exists already"):
        OnboardLog(path)
    assert path.read_text() == "an earlier flight\n"


def test_agent_with_an_existing_log_path_exits_2_before_flying(tmp_path: Path) -> None:
    """`cagetrack agent --log EXISTING` exits 2 with the reason, and the old log is untouched."""
    path = tmp_path / "vehicle.csv"
    path.write_text("an earlier flight\n")
    done = subprocess.run([sys.executable, "-m", "cagetrack.app", "agent", "--log", str(path),
                           "--startup-timeout", "5"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert "exists already" in done.stderr
    assert path.read_text() == "an earlier flight\n"


def test_an_uncreatable_log_path_is_a_clear_error(tmp_path: Path) -> None:
    """A log path under a regular file cannot be created: a CagetrackError says so, naming the path."""
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file")
    with pytest.raises(CagetrackError, match="cannot create vehicle log .*not-a-dir"):
        OnboardLog(blocker / "vehicle.csv")
    assert blocker.read_text() == "a file"
