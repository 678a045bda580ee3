"""The vehicle's rules between parameters (vehicle_agent.params.RULES): through the core and at a scenario's start."""

from __future__ import annotations

import subprocess
import sys

import pytest

from cagetrack.errors import OutOfRangeError
from cagetrack.modes import Mode
from vehicle_agent.context import SensorSample
from vehicle_agent.core import VehicleCore
from vehicle_agent.params import default_params


def test_depth_min_above_depth_max_is_refused_and_setpoints_still_work():
    """DEPTH_MIN_M 30 above DEPTH_MAX_M 20 is refused with both values; a 3 m setpoint is still taken after."""
    core = VehicleCore()
    with pytest.raises(OutOfRangeError, match="DEPTH_MIN_M 30 m must be below DEPTH_MAX_M 20 m"):
        core.set_param("DEPTH_MIN_M", 30.0)
    assert core.ctx.params["DEPTH_MIN_M"] == 0.0
    assert core.ctx.check_depth(3.0, "setpoint") == 3.0


@pytest.mark.parametrize("target", ["HOLD_DEPTH_M", "MIS_DEPTH_M"])
def test_a_default_target_outside_the_window_is_refused(target):
    """HOLD_DEPTH_M or MIS_DEPTH_M set beyond DEPTH_MAX_M (or above DEPTH_MIN_M) is refused, the old value kept."""
    core = VehicleCore(params=default_params(DEPTH_MIN_M=1.0))
    with pytest.raises(OutOfRangeError, match=f"{target} 25 m must be at most DEPTH_MAX_M 20 m"):
        core.set_param(target, 25.0)
    with pytest.raises(OutOfRangeError, match=f"DEPTH_MIN_M 1 m must be at most {target} 0.5 m"):
        core.set_param(target, 0.5)
    assert core.ctx.params[target] == 3.0


def test_tightening_the_window_past_a_target_is_accepted_and_the_target_refused_where_used():
    """DEPTH_MAX_M lowered to 2 m below HOLD_DEPTH_M 3 m is accepted; depth hold is then refused with the limits."""
    core = VehicleCore()
    assert core.set_param("DEPTH_MAX_M", 2.0) == 2.0
    core.sense(SensorSample(0.0, 1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"hold depth 3 m outside the depth limits \[0, 2\] m"):
        core.set_mode(Mode.DEPTH_HOLD, "test")


def test_scenario_params_are_one_change():
    """A scenario moving the window to [30, 60] with both targets at 40 starts, though DEPTH_MIN_M 30 alone
    would be refused against the default DEPTH_MAX_M 20."""
    p = default_params(DEPTH_MIN_M=30.0, HOLD_DEPTH_M=40.0, MIS_DEPTH_M=40.0, DEPTH_MAX_M=60.0)
    assert (p["DEPTH_MIN_M"], p["DEPTH_MAX_M"]) == (30.0, 60.0)


def test_agent_refuses_a_scenario_breaking_a_rule_at_start(tmp_path):
    """`cagetrack agent --scenario` with DEPTH_MIN_M 30 above DEPTH_MAX_M 20 exits 2 saying why, before flying."""
    path = tmp_path / "window.toml"
    path.write_text('[scenario]\nname = "window"\nduration_s = 5.0\n[control]\nmode = "depth_hold"\n'
                    "[params]\nDEPTH_MIN_M = 30.0\n")
    done = subprocess.run([sys.executable, "-m", "cagetrack.app", "agent", "--scenario", str(path), "--link",
                           "udp:127.0.0.1:1"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert "DEPTH_MIN_M 30 m must be below DEPTH_MAX_M 20 m" in done.stderr
