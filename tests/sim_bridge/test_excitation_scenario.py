"""The identification excitation run: depth schedule, planes lag, test signal, sensor columns."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cagetrack.app.simulate import run_scenario
from cagetrack.errors import CagetrackError, OutOfRangeError
from cagetrack.scenario import load_scenario
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant
from sim_bridge.sensors import APPENDIX_A_NOISE


def _write(tmp_path: Path, control: str, extra: str = "") -> Path:
    p = tmp_path / "sc.toml"
    p.write_text(f'[scenario]\nname = "t"\nduration_s = 60.0\n[vehicle]\ninitial_depth_m = 4.0\n{extra}\n'
                 f"[control]\n{control}\n")
    return p


def test_bundled_excitation_scenario_flies_depth_changes_between_4_and_10_m_with_noise() -> None:
    """The bundled run commands 4 and 10 m alternately, moves the vehicle metres, and has Appendix A noise."""
    sc = load_scenario("ident-excitation")
    assert sc.noise == pytest.approx(APPENDIX_A_NOISE)
    tr = run_scenario(dataclasses.replace(sc, duration_s=120.0))
    assert set(np.unique(tr.command_m)) == {4.0, 10.0}
    assert tr.depth_m.max() - tr.depth_m.min() > 3.0
    # the sensor columns carry the noise, the true columns do not
    resid = tr.meas_pitch_rad - tr.pitch_rad
    assert np.std(resid) == pytest.approx(0.04, rel=0.1)
    assert np.std(tr.meas_depth_m - tr.depth_m) == pytest.approx(APPENDIX_A_NOISE["depth_m"], rel=0.1)


def test_depth_schedule_sets_the_hold_target_at_its_times(tmp_path: Path) -> None:
    """A schedule [[0, 4], [20, 6]] holds 4 m, then commands 6 m from t = 20 s and the vehicle goes there."""
    tr = run_scenario(_write(tmp_path, 'mode = "depth_hold"\ndepth_schedule = [[0, 4.0], [20, 6.0]]'))
    assert np.all(tr.command_m[tr.t_s < 20.0] == 4.0)
    assert np.all(tr.command_m[tr.t_s >= 20.0] == 6.0)
    assert tr.depth_m[-1] > 5.0


def test_repeating_schedule_wraps_around(tmp_path: Path) -> None:
    """With depth_schedule_repeat_s = 10 the target of t = 23 s is the schedule's target at 3 s."""
    sc = load_scenario(_write(tmp_path, 'mode = "depth_hold"\ndepth_schedule = [[0, 4.0], [5, 9.0]]\n'
                                        "depth_schedule_repeat_s = 10.0"))
    assert sc.scheduled_depth_m(23.0) == 4.0
    assert sc.scheduled_depth_m(27.0) == 9.0


@pytest.mark.parametrize("control", [
    'mode = "mission"\ndepth_schedule = [[0, 4.0]]',
    'mode = "depth_hold"\ndepth_schedule = [[1, 4.0]]',
    'mode = "depth_hold"\ndepth_schedule = [[0, 4.0], [0, 5.0]]',
    'mode = "depth_hold"\ndepth_schedule = [[0, "deep"]]',
    'mode = "depth_hold"\ndepth_schedule = [[0, 4.0], [5, 9.0]]\ndepth_schedule_repeat_s = 4.0',
    'mode = "depth_hold"\nplanes_dither_rad = 0.9',
])
def test_bad_schedules_and_test_signals_are_refused(tmp_path: Path, control: str) -> None:
    """A schedule outside depth hold, not from 0, unordered, non-numeric, or too big a signal is refused."""
    with pytest.raises(CagetrackError):
        load_scenario(_write(tmp_path, control))


def test_planes_lag_follows_appendix_c_recurrence() -> None:
    """With tau = 0.5 the plant moves as if driven by lag(i) = 0.5 lag(i-1) + 0.5 cmd(i-1)."""
    c = load_coefficients("aries")
    lagged = LinearPlant(c, 0.125, 0.0, planes_lag_tau=0.5)
    direct = LinearPlant(c, 0.125, 0.0)
    cmds = np.random.default_rng(1).uniform(-0.4, 0.4, 50)
    applied = 0.0
    for cmd in cmds:
        lagged.step(float(cmd))
        direct.step(applied)
        applied = 0.5 * applied + 0.5 * float(cmd)
    np.testing.assert_allclose(lagged.x, direct.x, rtol=1e-12, atol=1e-14)


def test_planes_lag_outside_0_1_is_refused() -> None:
    """A lag tau of 0 or above 1 is not a lag and is refused."""
    with pytest.raises(OutOfRangeError):
        LinearPlant(load_coefficients("aries"), planes_lag_tau=0.0)
    with pytest.raises(OutOfRangeError):
        LinearPlant(load_coefficients("aries"), planes_lag_tau=1.5)


def test_test_signal_is_added_at_the_actuator_within_the_limit(tmp_path: Path) -> None:
    """A +-0.3 rad test signal makes the logged planes differ from the hold run's and never exceed 0.4 rad."""
    quiet = run_scenario(_write(tmp_path, 'mode = "depth_hold"\ndepth_schedule = [[0, 4.0]]'))
    loud = run_scenario(_write(tmp_path, 'mode = "depth_hold"\ndepth_schedule = [[0, 4.0]]\n'
                                         "planes_dither_rad = 0.3"))
    assert np.max(np.abs(loud.planes_rad)) <= 0.4
    assert np.std(loud.planes_rad) > 0.1 > np.std(quiet.planes_rad)


def test_scenario_with_a_bad_planes_lag_is_refused_at_load(tmp_path: Path) -> None:
    """A scenario asking for planes_lag_tau = 2 is refused when it is read, before anything flies."""
    with pytest.raises(OutOfRangeError, match="planes_lag_tau"):
        load_scenario(_write(tmp_path, 'mode = "depth_hold"', extra="planes_lag_tau = 2.0"))
