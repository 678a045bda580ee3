"""`cagetrack montecarlo`: drawn missions, reproducible, judged from the truth, summarised as stated."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import cagetrack
from cagetrack.app import montecarlo as mc
from cagetrack.app.cli import app
from cagetrack.app.simulate import run_scenario
from cagetrack.cage import CageMotion
from cagetrack.modes import Mode
from cagetrack.scenario import Scenario, load_scenario
from cagetrack.vehicle import load_coefficients

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
REPO = Path(__file__).resolve().parents[3]

# The bundled table, shortened: 110 s missions (40 s hold, the last 60 s judged) keep the tests fast.
SHORT = mc.DEFAULT_TABLE.read_text().replace("duration_s = 200.0", "duration_s = 110.0")


@pytest.fixture
def short_table(tmp_path) -> Path:
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    return path


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def percentile_by_hand(values: list[float], q: float) -> float:
    """The q-th percentile by linear interpolation between the order statistics (rank q/100 (n - 1))."""
    v = sorted(values)
    rank = q / 100.0 * (len(v) - 1)
    lo = math.floor(rank)
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (v[hi] - v[lo]) * (rank - lo)


def test_same_seed_same_missions_and_figures_whatever_the_jobs(short_table):
    """Two Monte Carlos with one seed draw and score the same missions, in one process or in two (the thesis's
    controller flies: the tool's reproducibility, not the product's speed, is under test)."""
    table = mc.load_table(short_table)
    a = [r.as_json() for r in mc.run_montecarlo(table, 2, seed=7, jobs=1, controllers=("thesis",))]
    b = [r.as_json() for r in mc.run_montecarlo(table, 2, seed=7, jobs=2, controllers=("thesis",))]
    assert a == b
    assert a[0]["draws"] != a[1]["draws"]  # the runs themselves differ


def test_different_seeds_draw_different_missions():
    """Seeds 1 and 2 give other draws for every drawn number of the first run (uniform draws never coincide)."""
    table = mc.load_table()
    one, two = mc.draw_mission(table, 1, 0), mc.draw_mission(table, 2, 0)
    uniform = {f"{t}.{k}" for t, keys in table.dists.items() for k, d in keys.items() if d.kind == "uniform"}
    shared = [k for k in one.keys() & two.keys() if k in uniform or k.startswith("truth.") or k.endswith(".seed")]
    assert len(shared) >= 10
    assert all(one[k] != two[k] for k in shared)
    assert mc.draw_mission(table, 1, 0) == one  # and a seed repeats


def test_draws_cover_the_tables_ranges():
    """Over 200 runs every drawn value lies in its table range and both cage models are flown."""
    table = mc.load_table()
    draws = [mc.draw_mission(table, 3, i) for i in range(200)]
    assert {d["cage.model"] for d in draws} == {"sine", "jonswap"}
    doc = tomllib.loads(mc.DEFAULT_TABLE.read_text())
    for d in draws:
        for key, value in d.items():
            table_name, name = key.split(".", 1)
            spec = doc.get(table_name, {}).get(name)
            if isinstance(spec, dict) and "uniform" in spec:
                lo, hi = spec["uniform"]
                assert lo <= value <= hi, key
        scale = doc["vehicle"]["coefficient_scale"]["uniform"]
        assert all(scale[0] <= d[f"truth.{n}"] <= scale[1] for n in doc["vehicle"]["scaled"])


def test_a_drawn_missions_truth_is_within_20_percent_of_the_design(tmp_path):
    """The scenario a run flies has a truth whose every hydrodynamic coefficient is 0.8 to 1.2 times the design's
    (not all equal to it), the rest unchanged, and the design the controllers are built from is the design."""
    table = mc.load_table()
    design = load_coefficients("aries")
    ratios = []
    for i in range(20):
        _, sc = mc.mission_scenario(table, 11, i, tmp_path / str(i))
        truth = load_coefficients(sc.truth)
        assert load_coefficients(sc.design) == design
        for f in dataclasses.fields(design):
            if f.name == "name":
                continue
            ratio = getattr(truth, f.name) / getattr(design, f.name)
            if f.name in mc.SCALABLE:
                assert 0.8 - 1e-12 <= ratio <= 1.2 + 1e-12, f.name
                ratios.append(ratio)
            else:
                assert ratio == 1.0, f.name
    assert np.std(ratios) > 0.05  # they are really scaled


def test_drawn_mission_is_the_thesis_mission_with_the_draws(tmp_path):
    """The drawn scenario holds the cage mean for the handoff time, then tracks, and flies the drawn noise, bias,
    latency and loss."""
    table = mc.load_table()
    draws, sc = mc.mission_scenario(table, 5, 0, tmp_path)
    assert sc.mode == Mode.MISSION and sc.controller == "product" and sc.duration_s == 200.0
    assert sc.params["HANDOFF_S"] == 40.0 and sc.params["MIS_DEPTH_M"] == draws["cage.mean_m"]
    assert sc.params["CAGE_PERIOD_S"] == 20.0
    assert sc.heave_force_bias_N == draws["vehicle.heave_force_bias_N"]
    assert sc.setpoint_latency_s == draws["link.setpoint_latency_s"]
    assert sc.setpoint_loss == draws["link.setpoint_loss"]
    assert sc.noise["depth_m"] == pytest.approx(draws["sensors.noise_scale"] * 0.15 / 3.28)
    assert sc.cage.mean_m == draws["cage.mean_m"]


def test_bundled_table_states_appendix_a_noise_and_ships_as_package_data():
    """The table's standard deviations at scale 1 are sim_bridge's Appendix A noise; the file is in cagetrack/data,
    which the wheel's package data (data/*.toml) carries."""
    from sim_bridge.sensors import APPENDIX_A_NOISE

    doc = tomllib.loads(mc.DEFAULT_TABLE.read_text())
    assert {k: doc["sensors"][k] for k in APPENDIX_A_NOISE} == pytest.approx(APPENDIX_A_NOISE, rel=1e-12)
    assert mc.DEFAULT_TABLE.resolve() == Path(cagetrack.__file__).resolve().parent / "data" / "sea-states.toml"
    package_data = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "data/*.toml" in package_data["cagetrack"]


def _held_still(amplitude_m: float, period_s: float) -> Scenario:
    """Depth hold at the cage's mean from rest there; the last step a crest (120 s: whole periods of 15 and 20 s),
    so the run does not end on a zero crossing, inside every band."""
    assert 120.0 % period_s == 0
    last_t_s = 120.0 + period_s / 4
    return Scenario(name="held-still", path=None, duration_s=last_t_s + 0.125, initial_depth_m=3.0,
                    cage=CageMotion(3.0, amplitude_m, period_s), mode=Mode.DEPTH_HOLD, controller="thesis",
                    params={"HOLD_DEPTH_M": 3.0})


def test_figures_of_a_vehicle_held_still_against_a_known_sine():
    """A vehicle holding the cage's mean depth against a 0.3 m, 15 s sine: over the last 60 s (four whole
    periods) RMS = A / sqrt 2, 100 % of the heave std, max |e| = A, never within 10 cm or settled."""
    tr = run_scenario(_held_still(0.3, 15.0))
    assert np.ptp(tr.depth_m) < 1e-9  # it did hold still: the error is the cage's own motion
    f = mc.mission_figures(tr.t_s, tr.error_m, tr.cage_m, handoff_s=40.0, window_s=60.0)
    assert f.rms_m == pytest.approx(0.3 / math.sqrt(2.0), rel=1e-9)
    assert f.rms_pct_heave_std == pytest.approx(100.0, rel=1e-6)
    assert f.max_abs_m == pytest.approx(0.3, rel=1e-9)
    assert not f.within_10cm and f.settle_10cm_s is None and f.settle_1cm_s is None


def test_figures_of_a_small_cage_within_10cm_from_the_handoff():
    """Against a 5 cm sine the still vehicle is within 10 cm throughout: settled under 10 cm at the handoff (0 s),
    never under 1 cm."""
    tr = run_scenario(_held_still(0.05, 20.0))
    f = mc.mission_figures(tr.t_s, tr.error_m, tr.cage_m, handoff_s=40.0, window_s=60.0)
    assert f.within_10cm and f.settle_10cm_s == 0.0 and f.settle_1cm_s is None
    assert f.rms_m == pytest.approx(0.05 / math.sqrt(2.0), rel=1e-9)


def test_settle_time_counts_from_the_handoff_to_the_last_step_outside():
    """|e| last at or above 1 cm at 52.0 s, handoff 40 s: settled 12.125 s after the handoff (the next step)."""
    t = np.arange(0, 100, 0.125)
    e = np.where(t <= 52.0, 0.5, 0.001)
    assert mc.settle_after_s(t, e, 40.0, 0.01) == pytest.approx(12.125)
    assert mc.settle_after_s(t, np.full_like(t, 0.02), 40.0, 0.01) is None


def test_json_summary_is_the_median_and_p95_of_the_per_run_figures(short_table, tmp_path):
    """The JSON's summary equals, per controller (the oracle too), the median and p95 (linear interpolation,
    computed here by hand) of the per-run RMS and the share of runs within 10 cm; the report writes its markdown
    and two PNG plots; the worst mission's scenario file flies again to its figure."""
    out = tmp_path / "mc.json"
    res = invoke("montecarlo", str(short_table), "--runs", "5", "--seed", "4", "--json", str(out),
                 "--report", str(tmp_path / "rep"), "--controllers", "thesis,oracle")
    assert res.exit_code == 0, res.output
    assert "RMS error, median" in res.output and all(who in res.output for who in ("thesis", "oracle"))
    doc = json.loads(out.read_text())
    assert doc["runs"] == 5 and len(doc["missions"]) == 5 and doc["seed"] == 4
    assert doc["controllers"] == ["thesis", "oracle"]
    for who in ("thesis", "oracle"):
        figs = [m["figures"][who] for m in doc["missions"]]
        rms = [f["rms_m"] for f in figs]
        s = doc["summary"][who]
        assert s["rms_m"]["median"] == pytest.approx(percentile_by_hand(rms, 50), rel=1e-12)
        assert s["rms_m"]["p95"] == pytest.approx(percentile_by_hand(rms, 95), rel=1e-12)
        assert s["within_10cm_share"] == sum(f["within_10cm"] for f in figs) / 5
        maxes = [f["max_abs_m"] for f in figs]
        assert s["max_abs_m"]["p95"] == pytest.approx(percentile_by_hand(maxes, 95), rel=1e-12)
    rep = tmp_path / "rep"
    assert json.loads((rep / "montecarlo.json").read_text())["summary"] == doc["summary"]
    assert "| RMS error, median |" in (rep / "summary.md").read_text()
    for name in ("typical.png", "worst.png"):
        assert (rep / name).read_bytes()[:8] == PNG_MAGIC
    # the worst mission's scenario file flies again to the figure the JSON holds for its run
    worst = max(doc["missions"], key=lambda m: m["figures"]["thesis"]["rms_m"])
    tr = run_scenario(dataclasses.replace(load_scenario(rep / "missions" / "worst.toml"), controller="thesis"))
    again = mc.mission_figures(tr.t_s, tr.error_m, tr.cage_m, 40.0, 60.0)
    assert again.rms_m == worst["figures"]["thesis"]["rms_m"]


def test_cli_refuses_a_missing_or_invalid_table_and_too_few_runs(tmp_path):
    """A missing table, an unknown key (named, with the nearest), a range outside the key's, a distribution where
    only a constant goes, and --runs 0 are each refused with exit 2 and the reason, before anything flies."""
    res = invoke("montecarlo", str(tmp_path / "nope.toml"), "--runs", "1")
    assert res.exit_code == 2 and "not found" in res.output
    bad = tmp_path / "bad.toml"
    bad.write_text(SHORT.replace("setpoint_loss =", "setpoint_los =").replace(
        "hs_m = { uniform = [0.1, 0.5] }", "hs_m = { uniform = [0.1, 30.0] }").replace(
        "window_s = 60.0", "window_s = { uniform = [40.0, 60.0] }"))
    res = invoke("montecarlo", str(bad), "--runs", "1")
    assert res.exit_code == 2
    text = " ".join(res.output.split())
    assert "unknown key link.setpoint_los; did you mean link.setpoint_loss?" in text
    assert "cage.hs_m.uniform[1] = 30 must be [0, 20]" in text
    assert "mission.window_s is the same for every mission" in text
    res = invoke("montecarlo", "--runs", "0")
    assert res.exit_code == 2 and "at least one mission" in res.output
    res = invoke("montecarlo", "--runs", "1", "--controllers", "thesis,oracel")
    assert res.exit_code == 2 and "oracel unknown" in " ".join(res.output.split())


def test_unknown_coefficient_and_a_backwards_range_are_refused(tmp_path):
    """scaled naming a coefficient that is not one, and a uniform range with low > high, are refused."""
    bad = tmp_path / "bad.toml"
    bad.write_text(SHORT.replace('scaled = ["Zw_dot"', 'scaled = ["Zw_dott"').replace(
        "setpoint_latency_s = { uniform = [0.0, 1.0] }", "setpoint_latency_s = { uniform = [1.0, 0.5] }"))
    with pytest.raises(mc.SeaStateError) as info:
        mc.load_table(bad)
    assert "'Zw_dott' is not a coefficient" in str(info.value)
    assert "must have low <= high" in str(info.value)
