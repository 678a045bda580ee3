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
    """Each scenario of the thesis's controller appears in the table and has a real PNG (the at-sea ones, the
    product's, do not: docs/at-sea.md reports them); the options table is there."""
    md_path = build_report(tmp_path, with_envelope=False)
    md = md_path.read_text()
    assert md_path.name == REPORT_NAME
    for path in list_scenarios():
        sc = load_scenario(path)
        name = sc.name
        if sc.controller != "thesis":
            assert f"[{name}]" not in md and not (tmp_path / "img" / f"{name}.png").exists()
            continue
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
    """The early handoff's cold-compensator jump is the planes step at 15 s and over six times every other
    step of the report's -1 s..+2 s window (0.304 rad against 0.046), bumpless makes it no larger than
    them; the window's maximum is what max_planes_step_rad reports; a run that tracks from 2.5 m never goes
    1 cm below the cage's deepest point."""
    import numpy as np

    sc = load_scenario("options-early-handoff")
    k = 120  # 15 s at 8 Hz
    for bumpless in (0, 1):
        tr = run_scenario(with_params(sc, ES_BUMPLESS=bumpless))
        assert tr.handoff_s == k * tr.scenario.dt_s
        steps = np.abs(np.diff(np.concatenate([[0.0], tr.planes_rad])))  # steps[i] = |planes[i] - planes[i-1]|
        window = steps[k - 8:k + 17]  # steps from 1 s before to 2 s after the takeover
        others = np.delete(window, 8)  # the takeover step itself left out: the comparison must not contain it
        assert handoff_jump_rad(tr) == pytest.approx(steps[k], abs=1e-15)
        assert max_planes_step_rad(tr) == pytest.approx(window.max(), abs=1e-15)
        if bumpless:
            assert handoff_jump_rad(tr) <= others.max()
        else:
            assert handoff_jump_rad(tr) > 6.0 * others.max()
    assert overshoot_m(run_scenario("fig10")) < 0.01


def test_max_planes_step_window_is_one_second_before_to_two_after_the_takeover():
    """A planes spike at the window's edges (the steps at 14 s and 17 s) counts, one step outside does not."""
    import dataclasses

    tr = run_scenario(with_params(load_scenario("options-early-handoff"), ES_BUMPLESS=1))
    k = 120
    base = max_planes_step_rad(tr)
    assert base < 0.01  # bumpless: the window's steps are all small
    for i, inside in ((k - 8, True), (k + 16, True), (k - 9, False), (k + 17, False)):
        planes = tr.planes_rad.copy()
        planes[i:] += 0.2  # step i grows by 0.2 rad, every other step stays as it was
        got = max_planes_step_rad(dataclasses.replace(tr, planes_rad=planes))
        spike = abs(tr.planes_rad[i] - tr.planes_rad[i - 1] + 0.2)
        assert got == pytest.approx(spike if inside else base, abs=1e-12), i


def test_cli_report_into_an_unwritable_place_fails_clearly(tmp_path):
    """`cagetrack report --out-dir` at a regular file exits 2 with an error, no traceback."""
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    r = subprocess.run([str(CAGETRACK), "report", "--no-envelope", "--out-dir", str(blocker)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "cannot write the report" in r.stderr
    assert "Traceback" not in r.stderr
