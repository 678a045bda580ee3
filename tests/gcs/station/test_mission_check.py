"""The mission check: criteria from the scenario file, verdicts, results folder, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cagetrack.errors import CagetrackError
from cagetrack.metrics import TrackingMetrics
from gcs.station.judge import judge, parse_expect

REPO = Path(__file__).resolve().parents[3]
MUST_FAIL = REPO / "docker" / "scenarios" / "must-fail-cage-period.toml"
CLI = [sys.executable, "-m", "cagetrack.app"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120)


def metrics(**kw) -> TrackingMetrics:
    base = dict(rms_last40_m=0.001, peak_last40_m=0.002, settle_s=70.0, saturated_share=0.0, handoff_s=40.0)
    return TrackingMetrics(**{**base, **kw})


@pytest.mark.parametrize("expect, message", [
    ({}, "no [expect]"),
    ({"peak_max_m": 0.01}, "unknown criterion"),
    ({"peak_last40_max_m": float("nan")}, "not finite"),
    ({"peak_last40_max_m": "small"}, "not a number"),
    ({"handoff_s": [41.0, 39.0]}, "low <= high"),
    ({"handoff_s": 40.0}, "[low, high]"),
])
def test_bad_criteria_refused(expect, message):
    """Empty, unknown, non-finite, non-numeric or inverted criteria are refused with the reason."""
    with pytest.raises(CagetrackError) as info:
        parse_expect(expect, "x.toml")
    assert message in str(info.value)


def test_judge_limits_and_windows():
    """A max criterion passes at or under its limit, a window only inside it."""
    v = judge(metrics(peak_last40_m=0.01, handoff_s=40.2),
              {"peak_last40_max_m": 0.01, "handoff_s": [39.9, 40.1], "rms_last40_max_m": 0.0005})
    assert [(c.key, c.passed) for c in v] == [("peak_last40_max_m", True), ("handoff_s", False),
                                             ("rms_last40_max_m", False)]


def test_metric_that_never_happened_fails():
    """Never settling fails a settling criterion however generous its limit."""
    (c,) = judge(metrics(settle_s=None), {"settle_after_handoff_max_s": 1e9})
    assert not c.passed and c.measured is None and "never" in c.text()


def test_sea_trial_passes_and_writes_results(tmp_path):
    """The sea-trial mission meets its criteria (handoff at 40 s, |e| < 1 cm): exit 0 and every result file."""
    res = run("mission-check", "sea-trial", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["passed"] is True and doc["scenario"] == "sea-trial"
    assert doc["metrics"]["handoff_s"] == 40.0  # the thesis's 40 s depth hold
    assert {c["key"] for c in doc["criteria"]} == {"handoff_s", "settle_after_handoff_max_s", "peak_last40_max_m"}
    assert "Verdict: **PASS**" in (tmp_path / "report.md").read_text()
    assert len((tmp_path / "trace.csv").read_text().splitlines()) == 1201
    assert (tmp_path / "mission.rrd").stat().st_size > 10_000


def test_untuned_cage_period_fails(tmp_path):
    """An 8 s cage with a 20 s internal model cannot be tracked to 1 cm: exit 1, verdict FAIL."""
    res = run("mission-check", str(MUST_FAIL), "--out", str(tmp_path), "--no-rrd")
    assert res.returncode == 1, res.stdout + res.stderr
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["passed"] is False
    failed = {c["key"] for c in doc["criteria"] if not c["passed"]}
    assert failed == {"settle_after_handoff_max_s", "peak_last40_max_m"}
    # Physics, not the code's own output: the residual is of the order of the 0.5 m amplitude.
    assert doc["metrics"]["peak_last40_m"] > 0.1
    assert not (tmp_path / "mission.rrd").exists()


def test_scenario_without_criteria_refused(tmp_path):
    """A scenario with no [expect] table exits 2 with the reason and writes nothing."""
    res = run("mission-check", "fig10", "--out", str(tmp_path / "out"))
    assert res.returncode == 2
    assert "no [expect]" in res.stderr
    assert not (tmp_path / "out").exists()


def test_malformed_scenario_refused(tmp_path):
    """A scenario with a malformed criterion exits 2 naming it, and writes nothing."""
    bad = tmp_path / "bad.toml"
    bad.write_text(MUST_FAIL.read_text().replace("peak_last40_max_m = 0.01", "peak_last40_max_m = 'tiny'"))
    res = run("mission-check", str(bad), "--out", str(tmp_path / "out"))
    assert res.returncode == 2
    assert "peak_last40_max_m" in res.stderr
    assert not (tmp_path / "out").exists()
