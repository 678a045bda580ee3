"""Closed-loop scenarios behave as the thesis reports (asserted on simulated time)."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from cagetrack.app.simulate import TRACE_COLUMNS, run_scenario
from cagetrack.errors import CagetrackError
from cagetrack.scenario import list_scenarios, load_scenario

DT = 0.125


@pytest.fixture(scope="module")
def traces():
    return {p.stem: run_scenario(p) for p in list_scenarios()
            if p.stem in {"sea-trial", "fig03", "fig10", "fig12", "fig13", "fig14", "fig15", "fig16"}}


def test_all_thesis_scenarios_ship(traces):
    """The sea-trial and every thesis figure scenario ship, 150 s long at 8 Hz."""
    assert set(traces) == {"sea-trial", "fig03", "fig10", "fig12", "fig13", "fig14", "fig15", "fig16"}
    for tr in traces.values():
        assert tr.t_s.size == 1200 and tr.t_s[1] - tr.t_s[0] == DT


def test_sea_trial_handoff_and_settling(traces):
    """The sea trial hands off at 40 s and |e| stays under 1 cm from about 26 s after (25.5 s)."""
    m = traces["sea-trial"].metrics()
    assert m.handoff_s == 40.0
    assert m.settle_after_handoff_s == pytest.approx(25.5, abs=1.0)
    modes = traces["sea-trial"].mode
    assert set(modes) == {"mission"}
    assert m.rms_last40_m < 1e-3


def test_figure_10_zero_error_after_about_20s(traces):
    """From 0.5 m off, |e| < 1 cm from about 19 s on (the thesis: about 20 s)."""
    m = traces["fig10"].metrics()
    assert m.settle_s == pytest.approx(19.0, abs=1.5)
    assert m.peak_last40_m < 1e-3


def test_figure_12_zero_error_after_about_88s(traces):
    """From the surface, gated at 1 m, |e| < 1 cm from about 88 s (the thesis: nearly 80 s)."""
    m = traces["fig12"].metrics()
    assert m.settle_s == pytest.approx(88.0, abs=3.0)
    tr = traces["fig12"]
    assert np.max(tr.depth_m) > 3.5 + 0.2  # "a large overshoot of mean depth initially"


def test_figure_13_damped_poles_overshoot_less(traces):
    """The damped set overshoots the cage's deepest point less than the tracking set and still tracks."""
    over_damped = np.max(traces["fig13"].depth_m) - 3.5
    over_tracking = np.max(traces["fig12"].depth_m) - 3.5
    assert over_damped < over_tracking
    assert traces["fig13"].metrics().rms_last40_m < 0.01


def test_figure_14_saturates_and_does_not_track(traces):
    """1 m at 20 s: planes saturated most of the time and no zero-error tracking."""
    m = traces["fig14"].metrics()
    assert m.saturated_share > 0.5
    assert m.settle_s is None and m.rms_last40_m > 0.05


def test_figure_15_tracks_1m_at_30s(traces):
    """1 m at 30 s with a 30 s design tracks with zero error."""
    m = traces["fig15"].metrics()
    assert m.settle_s is not None and m.settle_s < 110
    assert m.peak_last40_m < 0.01


def test_figure_16_period_mismatch_leaves_persistent_error(traces):
    """Designed for 20 s, the 22 s cage leaves an error that does not decay."""
    tr = traces["fig16"]
    err = np.abs(tr.error_m)
    assert tr.metrics().settle_s is None
    late = err[tr.t_s >= 110]
    mid = err[(tr.t_s >= 70) & (tr.t_s < 110)]
    assert late.max() > 0.03 and late.max() > 0.5 * mid.max()


def _fit_sinusoid(t, y, omega):
    H = np.column_stack([np.ones_like(t), np.sin(omega * t), np.cos(omega * t)])
    c, *_ = np.linalg.lstsq(H, y, rcond=None)
    return math.hypot(c[1], c[2]), math.atan2(c[2], c[1])


def test_figure_3_sliding_mode_lags_and_misses_amplitude(traces):
    """The sliding-mode regulator alone lags the 1 m, 20 s sinusoid and does not reach its amplitude."""
    tr = traces["fig03"]
    w = 2 * math.pi / 20.0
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
