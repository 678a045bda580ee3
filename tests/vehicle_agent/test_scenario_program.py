"""The scenario's test programme on the vehicle: hold-depth targets and the planes test signal."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cagetrack.app.simulate import run_scenario
from cagetrack.errors import OutOfRangeError
from cagetrack.modes import Mode
from cagetrack.scenario import Scenario, load_scenario
from vehicle_agent.context import SensorSample
from vehicle_agent.core import VehicleCore
from vehicle_agent.scenario_program import ScenarioProgram
from vehicle_agent.step import core_for as make_core


def test_test_signal_is_a_held_plus_minus_level_added_to_the_command_and_clipped() -> None:
    """ident-excitation: command + (+-0.3 rad held 1 s), clipped to ARIES's 0.4 rad; nothing after the run."""
    sc = load_scenario("ident-excitation")
    core = make_core(sc)
    prog = ScenarioProgram(sc, core)
    t = np.arange(sc.steps) * sc.dt_s
    added = np.array([prog.planes_rad(float(tk), 0.0, Mode.DEPTH_HOLD) for tk in t])
    assert set(np.unique(added)) == {-0.3, 0.3}
    # held 8 steps (1 s at 8 Hz): levels change only on whole seconds
    changes = np.nonzero(np.diff(added))[0] + 1
    assert changes.size > 100 and np.all(changes % 8 == 0)
    k = int(changes[0]) - 1
    assert prog.planes_rad(float(t[k]), 0.05, Mode.DEPTH_HOLD) == pytest.approx(0.05 + added[k])
    assert abs(prog.planes_rad(0.0, 0.4 * np.sign(added[0]), Mode.DEPTH_HOLD)) == 0.4  # clipped at the limit
    assert prog.planes_rad(sc.duration_s + 1.0, 0.123, Mode.DEPTH_HOLD) == 0.123
    plain = ScenarioProgram(load_scenario("sea-trial"), core)
    assert plain.planes_rad(10.0, 0.7, Mode.MISSION) == 0.7  # no test signal: the command untouched


def _started_excitation() -> tuple[Scenario, VehicleCore, ScenarioProgram]:
    """The excitation scenario's programme after its first step at 4 m."""
    sc = load_scenario("ident-excitation")
    core = make_core(sc)
    core.sense(SensorSample(0.0, 4.0, 0.0, 0.0))
    prog = ScenarioProgram(sc, core)
    prog.before_control(core, 0.0, None, starting=True)
    return sc, core, prog


def test_schedule_sets_the_hold_target_and_follow_cage_takes_the_cage_depth() -> None:
    """The schedule's 4 m / 10 m at its times; follow_cage takes the cage depth the vehicle has."""
    sc, core, prog = _started_excitation()
    assert core.ctx.hold_depth_m == 4.0
    core.set_mode(Mode.DEPTH_HOLD, "test")
    for t_s, want in ((9.875, 4.0), (10.0, 10.0), (19.875, 10.0), (20.0, 4.0), (1230.0, 10.0)):
        prog.before_control(core, t_s, None, starting=False)
        assert core.ctx.hold_depth_m == want, t_s
    fig03 = load_scenario("fig03")
    core = make_core(fig03)
    core.sense(SensorSample(0.0, 2.0, 0.0, 0.0))
    prog = ScenarioProgram(fig03, core)
    prog.before_control(core, 0.0, 2.75, starting=True)
    assert core.ctx.hold_depth_m == 2.75
    core.set_mode(Mode.DEPTH_HOLD, "test")
    prog.before_control(core, 0.125, None, starting=False)  # no cage depth yet: target kept
    assert core.ctx.hold_depth_m == 2.75
    prog.before_control(core, 0.25, 3.4, starting=False)
    assert core.ctx.hold_depth_m == 3.4


def _deep_schedule(tmp_path: Path) -> Path:
    p = tmp_path / "deep.toml"
    p.write_text('[scenario]\nname = "deep"\nduration_s = 20.0\n[vehicle]\ninitial_depth_m = 4.0\n'
                 '[control]\nmode = "depth_hold"\ndepth_schedule = [[0, 4.0], [10, 150.0]]\n')
    return p


def test_scheduled_depth_beyond_the_vehicles_limits_is_refused_before_the_run(tmp_path: Path) -> None:
    """A schedule to 150 m (DEPTH_MAX_M 20 m): run_scenario and `cagetrack agent` refuse it up front."""
    path = _deep_schedule(tmp_path)
    with pytest.raises(OutOfRangeError, match=r"depth_schedule at 10 s: 150 m outside the depth limits"):
        run_scenario(path)
    done = subprocess.run([sys.executable, "-m", "cagetrack.app", "agent", "--scenario", str(path), "--link",
                           "udp:127.0.0.1:1"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "150 m outside the depth limits" in done.stderr
    # with the limit raised in the scenario's parameters the same schedule is accepted
    sc = dataclasses.replace(load_scenario(path), params={"DEPTH_MAX_M": 200.0}, duration_s=1.0)
    assert run_scenario(sc).command_m[0] == 4.0


def test_programme_ends_for_good_when_the_vehicle_leaves_the_scenarios_mode() -> None:
    """Surfaced mid-run by an operator: no more schedule targets and no test signal, even back in depth hold."""
    sc, core, prog = _started_excitation()
    core.set_mode(Mode.DEPTH_HOLD, "scenario start")
    assert prog.planes_rad(0.0, 0.0, Mode.DEPTH_HOLD) != 0.0 and prog.ended is None
    core.set_mode(Mode.SURFACE, "operator")
    prog.before_control(core, 10.0, None, starting=False)
    assert core.ctx.hold_depth_m == 4.0  # the schedule's 10 m not taken
    assert prog.planes_rad(10.0, 0.05, Mode.SURFACE) == 0.05
    assert prog.ended == "the vehicle left depth_hold for surface"
    core.set_mode(Mode.DEPTH_HOLD, "operator")
    prog.before_control(core, 10.125, None, starting=False)
    assert core.ctx.hold_depth_m == 4.0
    assert prog.planes_rad(10.125, 0.05, Mode.DEPTH_HOLD) == 0.05
    # before the scenario's mode is first entered (a refused start) nothing is added and nothing ends
    fresh = ScenarioProgram(sc, make_core(sc))
    assert fresh.planes_rad(0.0, 0.05, Mode.SURFACE) == 0.05 and fresh.ended is None
