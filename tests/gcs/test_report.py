"""The reproduction report: every scenario in it, plots written, deterministic, clear errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cagetrack.app.report import REPORT_NAME, build_report, handoff_jump_rad, max_planes_step_rad, overshoot_m
from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import list_scenarios, load_scenario, with_params

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CAGETRACK = Path(sys.executable).with_name("cagetrack")


@pytest.mark.slow
def test_report_has_a_row_and_a_plot_for_every_bundled_scenario(tmp_path):
    """Each scenario appears in the table and has a real PNG; the options table is there."""
    md_path = build_report(tmp_path, with_envelope=False)
    md = md_path.read_text()
    assert md_path.name == REPORT_NAME
    for path in list_scenarios():
        name = load_scenario(path).name
        assert f"| [{name}](#{name}) |" in md
        png = tmp_path / "img" / f"{name}.png"
        assert png.read_bytes()[:8] == PNG_MAGIC
        assert f"](img/{name}.png)" in md
    assert "## What the options gain" in md
    assert (tmp_path / "img" / "options.png").read_bytes()[:8] == PNG_MAGIC
    assert "## Tracking envelope" not in md  # --no-envelope


@pytest.mark.slow
def test_regenerating_the_report_changes_no_byte(tmp_path):
    """Two runs give identical markdown and PNGs (no timestamps, no PNG metadata)."""
    a, b = tmp_path / "a", tmp_path / "b"
    build_report(a, with_envelope=False)
    build_report(b, with_envelope=False)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_takeover_measures_follow_the_trace():
    """The early handoff's cold-compensator jump is the planes step at 15 s and at most the largest
    step around it; a run that tracks from 2.5 m never goes 1 cm below the cage's deepest point."""
    tr = run_scenario(with_params(load_scenario("options-early-handoff"), ES_BUMPLESS=0))
    k = 120  # 15 s at 8 Hz
    assert handoff_jump_rad(tr) == pytest.approx(abs(tr.planes_rad[k] - tr.planes_rad[k - 1]))
    assert handoff_jump_rad(tr) <= max_planes_step_rad(tr)
    assert overshoot_m(run_scenario("fig10")) < 0.01


def test_cli_report_into_an_unwritable_place_fails_clearly(tmp_path):
    """`cagetrack report --out-dir` at a regular file exits 2 with an error, no traceback."""
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    r = subprocess.run([str(CAGETRACK), "report", "--no-envelope", "--out-dir", str(blocker)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "cannot write the report" in r.stderr
    assert "Traceback" not in r.stderr
