"""The cagetrack command line, run as a real process."""

from __future__ import annotations

import csv
import subprocess
import sys

CLI = [sys.executable, "-m", "cagetrack.app"]


def run(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120, cwd=cwd)


def test_sim_prints_table_and_writes_csv(tmp_path):
    """`cagetrack sim sea-trial --out` prints the metrics and writes the trace CSV."""
    out = tmp_path / "trace.csv"
    res = run("sim", "sea-trial", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "handoff at" in res.stdout and "40.000 s" in res.stdout
    with open(out) as fh:
        assert len(list(csv.reader(fh))) == 1201


def test_sim_unknown_scenario_fails_clearly():
    """An unknown scenario exits non-zero naming the bundled ones."""
    res = run("sim", "fig99")
    assert res.returncode != 0
    assert "not found" in res.stderr and "sea-trial" in res.stderr


def test_operator_errors_keep_bracketed_text():
    """An operator command's error quotes what was typed even when it looks like rich markup ('[x]')."""
    res = run("gcs", "setpoint", "[x]")
    assert res.returncode == 2
    assert "'[x]'" in res.stderr, res.stderr
