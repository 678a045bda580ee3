"""Closed-loop scenarios against the thesis's own figures (section V.A, V.B, II.C), on simulated time.

Every expected figure is read from tests/reference/aries_thesis.toml (``[expected.simulation]``,
``[expected.experiment]``, ``[expected.sliding_mode_simulation]``), never from what the code produced.
:data:`THESIS_CHECKS` lists, per scenario, the thesis's value, the tolerance and why it is that wide;
where the product differs from the thesis the test's docstring says so and why.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import tomllib
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from cagetrack.app.simulate import TRACE_COLUMNS, run_scenario
from cagetrack.errors import CagetrackError
from cagetrack.scenario import list_scenarios, load_scenario

REFERENCE_PATH = Path(__file__).resolve().parents[1] / "reference" / "aries_thesis.toml"
#: The vendored reference (a superset of ../shared's: the added keys cite the thesis's page).
REFERENCE = tomllib.loads(REFERENCE_PATH.read_text())
SIM = REFERENCE["expected"]["simulation"]
EXPERIMENT = REFERENCE["expected"]["experiment"]
SMC_SIM = REFERENCE["expected"]["sliding_mode_simulation"]
GATE_M = REFERENCE["expected"]["error_space"]["compensator_gate_m"]
DT = REFERENCE["vehicle"]["aries"]["dt"]

#: "Zero error", as the product's metrics count it (cagetrack.metrics.SETTLE_BAND_M).
STRICT_BAND_M = 0.01
#: "Good tracking" as it can be read off a printed figure: the thesis's times are read by eye from
#: depth plots spanning metres (0-4.5 m in Figure 12), where 5 cm is about a line's width.
EYE_BAND_M = 0.05


class ThesisCheck(NamedTuple):
    """One row of :data:`THESIS_CHECKS`."""

    figure: str
    thesis: float | str
    tolerance: str
    why: str


#: scenario -> (figure, thesis value, tolerance, why). Measured values are quoted in the tests' docstrings.
THESIS_CHECKS: dict[str, ThesisCheck] = {
    "fig10": ThesisCheck(
        "Figure 10", SIM["zero_error_after_s_from_0p5m_offset"],
        "|e| < 5 cm by 20 s; |e| < 1 cm from 20 s +- 2.5 s; then |e| < 1 um",
        "the thesis's 20 s is read off the figure; the band chosen for 'zero error' alone moves the time by "
        "2 s (5 cm: 16.8 s, 1 cm: 18.9 s). A linear, noise-free loop with an internal model tracks to "
        "rounding, so the steady state is held to 1 um (a Tustin compensator leaves 0.15 mm)."),
    "fig12": ThesisCheck(
        "Figure 12", SIM["zero_error_after_s_from_0m"],
        "|e| < 5 cm from 70-80 s ('nearly 80'); |e| < 1 cm from 80 s +- 10 s",
        "'nearly 80 seconds to reach good tracking' is judged by eye: our 5 cm time (76 s) is that. The "
        "stricter 1 cm time (88 s) adds the linear tail after the last saturated step (63 s); 10 s admits it."),
    "fig13": ThesisCheck(
        "Figure 13", SIM["fig13_claim"],
        "overshoot below Figure 12's; from Figure 10's start, |e| < 1 cm at least 10 s later than the "
        "tracking set",
        "the thesis states no numbers; 'longer time' is checked like for like (same start), since from the "
        "surface the tracking set's saturation dominates (see the test)."),
    "fig14": ThesisCheck(
        "Figure 14", SIM["amplitude_1m_period_20s"],
        "saturated > 50 % of all steps and of the last 40 s; never |e| < 1 cm to the end; RMS > 5 cm",
        "'continually being saturated': more than half the time, also at the end; 1 m exceeds the planes' "
        "authority 0.4 |G(j w)| = 0.94 m at 20 s, so zero error is impossible, not merely slow."),
    "fig15": ThesisCheck(
        "Figure 15", SIM["amplitude_1m_period_30s"],
        "|e| < 1 cm reached and kept; |e| < 1 um over the last 40 s",
        "'could track': zero error, held to rounding as for Figure 10; 1 m is inside the 2.15 m authority at 30 s."),
    "fig16": ThesisCheck(
        "Figure 16", SIM["model_20s_actual_22s"],
        "late |e| peak within 1 % of 0.5 |e/r| of the sampled loop at 2 pi / 22 s (0.101 m)",
        "a linear loop's steady error is its frequency response: the non-zero error is predicted, not pinned."),
    "sea-trial": ThesisCheck(
        "Figures 17-20 (V.B)", EXPERIMENT["smc_phase_s"],
        "handoff at 40 s within the 1 m gate; |e| < 5 cm within Figure 10's 20 s of it, < 1 cm within 30 s; "
        "mean error over the last 40 s under 1 mm",
        "the thesis prints no settling time for the trial; the nearest is Figure 10 (same controller and "
        "cage, compensator started from zero inside the gate). The 0.25 m offset of the sea is a buoyancy "
        "mismatch the thesis's simulation (and ours) leaves out: Figure 20, with it removed, is near zero."),
    "fig03": ThesisCheck(
        "Figure 3 (II.C)", SMC_SIM["fig03_claim"],
        "depth amplitude < 80 % of the command's; lag 0.3 rad to pi over the last 40 s",
        "'significant' lag and 'inability to match amplitude' are qualitative: we measure 36 % and 2.4 rad."),
}


def _settle_s(trace, band_m: float, after_s: float = 0.0) -> float | None:
    """Time from which |e| < band_m to the end (counted from ``after_s``); None if never."""
    err = np.abs(trace.error_m)
    outside = np.nonzero(err >= band_m)[0]
    if outside.size and outside[-1] == err.size - 1:
        return None
    start = float(trace.t_s[outside[-1] + 1]) if outside.size else float(trace.t_s[0])
    return start - after_s


def _sampled_error_gain(cage_period_s: float, design_period_s: float) -> complex:
    """e/r of the sampled closed loop (eq 51 plant, the runtime controller) at the cage frequency."""
    from cagetrack.vehicle import design_model, full_model, load_coefficients
    from tests.vehicle_agent.controllers.sampled_loop import error_gain, probe_runtime_law, sampled_closed_loop
    from vehicle_agent.controllers.error_space import ErrorSpaceController, design_error_space

    coeffs = load_coefficients("aries")
    design = design_error_space(design_model(coeffs), design_period_s, "tracking", DT)
    loop = sampled_closed_loop(probe_runtime_law(ErrorSpaceController(design)), full_model(coeffs), DT)
    return error_gain(loop, 2.0 * math.pi / cage_period_s, DT)


@pytest.fixture(scope="module")
def traces():
    return {p.stem: run_scenario(p) for p in list_scenarios()
            if p.stem in {"sea-trial", "fig03", "fig10", "fig12", "fig13", "fig14", "fig15", "fig16"}}


def _subset_equal(small: dict, big: dict, where: str = "") -> list[str]:
    """Keys of ``small`` missing from ``big`` or with another value there."""
    bad = []
    for k, v in small.items():
        if isinstance(v, dict) and isinstance(big.get(k), dict):
            bad += _subset_equal(v, big[k], f"{where}{k}.")
        elif big.get(k) != v:
            bad.append(f"{where}{k}")
    return bad


def test_vendored_reference_holds_every_shared_number_unchanged():
    """The vendored reference agrees with ../shared's file on every number the latter has (it only adds)."""
    root = Path(__file__).resolve().parents[2]
    # ../shared beside the checkout (as tests/conftest.py looks), or beside the worktrees' parent
    found = [p for p in (root.parent / "shared", root.parent.parent / "shared")
             if (p / "reference" / "aries_thesis.toml").is_file()]
    if not found:
        pytest.skip("no shared reference file beside this checkout")
    shared = tomllib.loads((found[0] / "reference" / "aries_thesis.toml").read_text())
    assert _subset_equal(shared, REFERENCE) == []


def test_checks_table_covers_every_thesis_scenario(traces):
    """Every thesis scenario has a row (figure, thesis value, tolerance, why) and every row a scenario."""
    assert set(THESIS_CHECKS) == set(traces)
    for row in THESIS_CHECKS.values():
        assert row.figure and row.tolerance and len(row.why) > 40


def test_all_thesis_scenarios_ship(traces):
    """The sea-trial and every thesis figure scenario ship, as long as Appendix D's runs (150 s) at 8 Hz."""
    assert set(traces) == {"sea-trial", "fig03", "fig10", "fig12", "fig13", "fig14", "fig15", "fig16"}
    for tr in traces.values():
        assert tr.t_s.size == round(SIM["duration_s"] / DT) and tr.t_s[1] - tr.t_s[0] == DT


def test_scenarios_are_set_up_as_the_thesis_describes_them(traces):
    """Each scenario's start, cage and design period are the thesis's, with both options off."""
    sc = {name: tr.scenario for name, tr in traces.items()}
    mean = SIM["mean_depth_m"]
    for s in sc.values():
        assert s.params.get("ES_ANTIWINDUP") == 0 and s.params.get("ES_BUMPLESS") == 0, s.name
    f10 = sc["fig10"]
    assert (f10.cage.mean_m, f10.cage.amplitude_m, f10.cage.period_s) == (
        mean, SIM["fig10_amplitude_m"], SIM["fig10_period_s"])
    assert f10.initial_depth_m == mean - SIM["fig10_initial_offset_m"]
    for name in ("fig12", "fig13"):
        assert sc[name].initial_depth_m == SIM["fig12_initial_depth_m"]
        assert (sc[name].cage.amplitude_m, sc[name].cage.period_s) == (f10.cage.amplitude_m, f10.cage.period_s)
    assert sc["fig12"].params.get("ES_POLE_SET", 0) == 0 and sc["fig13"].params["ES_POLE_SET"] == 1
    assert (sc["fig14"].cage.amplitude_m, sc["fig14"].cage.period_s) == (SIM["fig14_amplitude_m"],
                                                                         SIM["fig14_period_s"])
    assert (sc["fig15"].cage.amplitude_m, sc["fig15"].cage.period_s) == (SIM["fig15_amplitude_m"],
                                                                         SIM["fig15_period_s"])
    assert sc["fig15"].params["CAGE_PERIOD_S"] == SIM["fig15_period_s"]  # "design at 30 s"
    assert sc["fig16"].params["CAGE_PERIOD_S"] == SIM["fig16_model_period_s"]
    assert sc["fig16"].cage.period_s == SIM["fig16_actual_period_s"]
    assert (sc["fig03"].cage.amplitude_m, sc["fig03"].cage.period_s) == (SMC_SIM["fig03_amplitude_m"],
                                                                         SMC_SIM["fig03_period_s"])
    trial = sc["sea-trial"]
    assert (trial.cage.mean_m, trial.cage.amplitude_m, trial.cage.period_s) == (
        EXPERIMENT["cage_mean_m"], EXPERIMENT["cage_amplitude_m"], EXPERIMENT["cage_period_s"])
    assert trial.params["HANDOFF_S"] == EXPERIMENT["smc_phase_s"]
    assert trial.params["MIS_DEPTH_M"] == EXPERIMENT["dive_depth_m"]


def test_sea_trial_hands_off_at_40s_inside_the_gate_and_tracks_with_zero_offset(traces):
    """Sliding mode for 40 s brings the vehicle inside the 1 m gate; cage tracking then reaches |e| < 5 cm
    within Figure 10's 20 s and 1 cm within 30 s, and the mean error of the last 40 s is under 1 mm.

    The thesis prints no settling time for the trial (Figures 17-20): measured, 18.4 s to 5 cm, 25.5 s to
    1 cm. At sea ARIES ran 0.25 m deep, "a buoyancy mismatch" the simulation leaves out ("the simulated
    response of the controller shows no offset", V.B), so the simulated offset is held to the thesis's
    simulated 0, not the observed 0.25 m; Figure 20 (offset removed) shows the near-zero error asserted here.
    """
    tr = traces["sea-trial"]
    m = tr.metrics()
    handoff = EXPERIMENT["smc_phase_s"]
    assert m.handoff_s == handoff
    k = int(round(handoff / DT))
    assert abs(tr.error_m[k]) <= GATE_M  # the sliding mode's job: "within a one-meter depth band"
    assert _settle_s(tr, EYE_BAND_M, handoff) <= SIM["zero_error_after_s_from_0p5m_offset"]
    assert _settle_s(tr, STRICT_BAND_M, handoff) <= SIM["zero_error_after_s_from_0p5m_offset"] + 10.0
    assert m.settle_after_handoff_s == _settle_s(tr, STRICT_BAND_M, handoff)  # the metric counts the same way
    last = tr.t_s >= tr.t_s[-1] - 40.0 + 1e-9
    assert abs(np.mean(tr.error_m[last]) - EXPERIMENT["simulated_offset_m"]) < 1e-3
    assert m.peak_last40_m < 1e-3
    assert set(tr.mode) == {"mission"}


def test_figure_10_zero_error_after_about_20s(traces):
    """From 0.5 m off, |e| < 5 cm by 20 s and < 1 cm from 20 +- 2.5 s on, then zero error to 1 um.

    Measured: 16.8 s (5 cm), 18.9 s (1 cm), peak |e| over the last 40 s 3e-11 m.
    """
    tr = traces["fig10"]
    thesis_s = THESIS_CHECKS["fig10"].thesis
    assert _settle_s(tr, EYE_BAND_M) <= thesis_s
    assert tr.metrics().settle_s == pytest.approx(thesis_s, abs=2.5)
    assert tr.metrics().peak_last40_m < 1e-6


def test_figure_12_good_tracking_after_nearly_80s(traces):
    """From the surface, gated at 1 m: |e| < 5 cm from just under 80 s, < 1 cm from 80 +- 10 s, after an
    initial saturation period and a large overshoot of the mean depth; the compensator is zero while |e| > 1 m.

    The thesis: "nearly 80 seconds to reach good tracking ... mainly due to the initial planes saturation
    period ... a large overshoot of mean depth initially". Measured: 76.3 s (5 cm), 87.9 s (1 cm); the
    planes saturate 36 % of the run, last at 62.9 s, never after 70 s; the vehicle reaches 4.27 m, 1.27 m
    below the 3 m mean. The 1 cm time differs from the thesis's 80 s because "good tracking" in the thesis
    is read off Figure 12 by eye (see EYE_BAND_M); the 12 s between the two bands is the loop's linear tail.
    """
    tr = traces["fig12"]
    thesis_s = THESIS_CHECKS["fig12"].thesis
    assert thesis_s - 10.0 <= _settle_s(tr, EYE_BAND_M) <= thesis_s
    assert tr.metrics().settle_s == pytest.approx(thesis_s, abs=10.0)
    saturated_t = tr.t_s[tr.saturated]
    assert tr.metrics().saturated_share > 0.3
    assert 50.0 < saturated_t.max() < 70.0  # an initial period, most of the delay
    cage = tr.scenario.cage
    assert np.max(tr.depth_m) - cage.mean_m > 2.0 * cage.amplitude_m  # "a large overshoot of mean depth"
    assert tr.metrics().peak_last40_m < 1e-4
    # the 1 m gate (V.A): while |e| > 1 m the compensator is held at exactly zero, then it runs
    gated = np.abs(tr.error_m) > GATE_M
    assert gated.sum() > 8 and not gated[-1]
    assert np.all(tr.xcom1[gated] == 0.0) and np.all(tr.xcom2[gated] == 0.0)
    assert np.max(np.abs(tr.xcom1[~gated])) > 0.1


def test_figure_13_damped_poles_overshoot_less_and_take_longer_like_for_like(traces):
    """The damped set overshoots less than Figure 12 from the surface and still reaches zero error; from the
    Figure 10 start it needs at least 10 s longer than the tracking set to reach |e| < 1 cm.

    Measured: 0.055 m below the cage's deepest point against 0.77 m; from 2.5 m, 46.3 s against 18.9 s.
    Where the product differs: from the surface the damped set settles sooner than Figure 12 (56.9 s
    against 87.9 s), because it saturates the planes 2.9 % of the run against 36 %, and Figure 12's delay is
    its saturation ("mainly due to the initial planes saturation period"). The thesis's "longer time" holds
    like for like, and in the sampled loop's slowest mode (tests/vehicle_agent/controllers/test_error_space.py).
    """
    deepest = traces["fig12"].scenario.cage.mean_m + traces["fig12"].scenario.cage.amplitude_m
    assert np.max(traces["fig13"].depth_m) - deepest < np.max(traces["fig12"].depth_m) - deepest
    m13 = traces["fig13"].metrics()
    assert m13.settle_s is not None and m13.peak_last40_m < 1e-3
    assert m13.saturated_share < 0.1 < 0.3 < traces["fig12"].metrics().saturated_share
    f10 = load_scenario("fig10")
    damped_from_f10 = run_scenario(dataclasses.replace(f10, params={**f10.params, "ES_POLE_SET": 1}))
    assert damped_from_f10.metrics().settle_s > traces["fig10"].metrics().settle_s + 10.0


def test_figure_14_saturates_continually_and_does_not_track(traces):
    """1 m at 20 s is beyond the planes' 0.94 m authority: saturated most of the time, to the end, and no
    zero-error tracking (measured: saturated 93 % overall, 96 % of the last 40 s; RMS 23 cm)."""
    from cagetrack.app.envelope import authority_bound_m

    tr = traces["fig14"]
    assert authority_bound_m(SIM["fig14_period_s"]) < SIM["fig14_amplitude_m"]
    m = tr.metrics()
    last = tr.t_s >= tr.t_s[-1] - 40.0 + 1e-9
    assert m.saturated_share > 0.5 and np.mean(tr.saturated[last]) > 0.5
    assert m.settle_s is None and m.rms_last40_m > 0.05


def test_figure_15_tracks_1m_at_30s(traces):
    """1 m at 30 s, inside the 2.15 m authority, with a 30 s design: zero error reached and held to 1 um
    (measured: |e| < 1 cm from 49.8 s, peak over the last 40 s 1e-8 m)."""
    from cagetrack.app.envelope import authority_bound_m

    assert authority_bound_m(SIM["fig15_period_s"]) > SIM["fig15_amplitude_m"]
    m = traces["fig15"].metrics()
    assert m.settle_s is not None
    assert m.peak_last40_m < 1e-6


def test_figure_16_period_mismatch_leaves_the_predicted_persistent_error(traces):
    """Designed for 20 s, the 22 s cage leaves an error that does not decay, of the size the sampled loop's
    frequency response predicts: 0.5 m x |e/r(2 pi / 22 s)| = 0.101 m (measured late peak: 0.1012 m)."""
    tr = traces["fig16"]
    err = np.abs(tr.error_m)
    assert tr.metrics().settle_s is None
    late = err[tr.t_s >= 110]
    mid = err[(tr.t_s >= 70) & (tr.t_s < 110)]
    predicted_m = tr.scenario.cage.amplitude_m * abs(_sampled_error_gain(SIM["fig16_actual_period_s"],
                                                                         SIM["fig16_model_period_s"]))
    assert late.max() == pytest.approx(predicted_m, rel=0.01)
    assert late.max() > 0.99 * mid.max()  # persistent: the last 40 s as large as the 40 s before
    # designed for the cage it meets, the same loop would have no error at all
    assert abs(_sampled_error_gain(SIM["fig16_actual_period_s"], SIM["fig16_actual_period_s"])) < 1e-9


def _fit_sinusoid(t, y, omega):
    H = np.column_stack([np.ones_like(t), np.sin(omega * t), np.cos(omega * t)])
    c, *_ = np.linalg.lstsq(H, y, rcond=None)
    return math.hypot(c[1], c[2]), math.atan2(c[2], c[1])


def test_figure_3_sliding_mode_lags_and_misses_amplitude(traces):
    """The sliding-mode regulator alone lags the 1 m, 20 s sinusoid and does not reach its amplitude
    (Figure 3: "a significant phase lag ... an inability to match amplitude"; measured 36 % and 2.4 rad)."""
    tr = traces["fig03"]
    w = 2 * math.pi / SMC_SIM["fig03_period_s"]
    last = tr.t_s >= 110
    amp_v, ph_v = _fit_sinusoid(tr.t_s[last], tr.depth_m[last], w)
    amp_c, ph_c = _fit_sinusoid(tr.t_s[last], tr.cage_m[last], w)
    lag_rad = (ph_c - ph_v) % (2 * math.pi)
    assert amp_v < 0.8 * amp_c
    assert 0.3 < lag_rad < math.pi  # a significant phase lag
    assert tr.metrics().rms_last40_m > 0.3


def test_trace_csv_columns(tmp_path, traces):
    """The CSV has a header with the required columns and one row per 0.125 s step."""
    path = tmp_path / "trace.csv"
    traces["sea-trial"].write_csv(path)
    with open(path) as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    for col in ("t_s", "depth_m", "command_m", "planes_rad", "mode", "error_m"):
        assert col in header
    assert tuple(header) == TRACE_COLUMNS
    assert len(rows) == 1 + 1200
    t = [float(r[0]) for r in rows[1:]]
    assert t[0] == 0.0 and t[-1] == pytest.approx(149.875)


def test_planes_column_is_the_command_applied_during_the_step(traces):
    """Replaying the CSV's planes through the plant reproduces the recorded depth."""
    from cagetrack.vehicle import load_coefficients
    from sim_bridge.plant import LinearPlant

    tr = traces["fig10"]
    plant = LinearPlant(load_coefficients("aries"), DT, tr.depth_m[0])
    for k in range(tr.t_s.size - 1):
        plant.step(tr.planes_rad[k])
        assert plant.depth_m == pytest.approx(tr.depth_m[k + 1], abs=1e-12)


def test_unknown_scenario_and_bad_files(tmp_path):
    """Unknown names, bad TOML and unknown modes are refused with clear messages."""
    with pytest.raises(CagetrackError, match="not found"):
        load_scenario("fig99")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\n")
    with pytest.raises(CagetrackError):
        load_scenario(bad)
    bad.write_text('[control]\nmode = "hover"\n')
    with pytest.raises(CagetrackError, match="hover"):
        load_scenario(bad)
    bad.write_text('[cage]\nperiod_s = nan\n')
    with pytest.raises(ValueError):
        load_scenario(bad)
