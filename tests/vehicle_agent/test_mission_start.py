"""MISSION_START's restart from an item (and ending after another), and the current item set, on the linear plant."""

from __future__ import annotations

import pytest

from cagetrack.errors import ModeChangeRefused, OutOfRangeError
from cagetrack.mission import MissionItem
from cagetrack.modes import Mode
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import SensorSample
from vehicle_agent.core import VehicleCore

DT_S = 0.125
PLAN = (MissionItem("hold_depth", 10.0, 2.0), MissionItem("hold_depth", 10.0, 6.0),
        MissionItem("hold_depth", 10.0, 4.0), MissionItem("surface"))


class Flight:
    """A core flying PLAN on the ARIES linear plant (no noise), the cage relayed at 3 m each step."""

    def __init__(self, plan=PLAN) -> None:
        self.core = VehicleCore()
        self.core.modes.mission.load(plan)
        self.plant = LinearPlant(load_coefficients("aries"), DT_S, 0.0)
        self.k = 0

    def sense(self) -> None:
        t = self.k * DT_S
        p = self.plant
        self.core.push_setpoint(CageSetpoint(3.0, 0.0, t))
        self.core.sense(SensorSample(t, p.depth_m, float(p.x[2]), float(p.x[1]), p.depth_rate_m_s))

    def fly(self, seconds: float) -> list[float | None]:
        """Step for ``seconds``; the commanded depth at each step."""
        commands = []
        for _ in range(int(round(seconds / DT_S))):
            if self.core.ctx.sample is None or self.core.ctx.sample.t_s < self.k * DT_S:
                self.sense()
            res = self.core.control()
            self.plant.step(res.planes_rad)
            commands.append(res.output.command_m)
            self.k += 1
        return commands


def test_mission_start_enters_mission_at_the_first_item():
    """MISSION_START from item 1 in SURFACE enters MISSION holding 6 m (item 1) at once, and the plant dives
    towards 6 m, not 2 m."""
    f = Flight()
    f.sense()
    assert f.core.start_mission(1, None, "test") is Mode.MISSION
    assert f.core.modes.mission.index == 1
    commands = f.fly(9.0)
    assert set(commands) == {6.0}
    assert f.plant.depth_m > 2.5  # already past item 0's 2 m on the way to 6 m


def test_mission_start_while_flying_restarts_from_the_item():
    """Flying item 2, MISSION_START from 0 restarts at item 0 (2 m) with its full 10 s, said as a restart."""
    f = Flight()
    f.sense()
    f.core.set_mode(Mode.MISSION, "test")
    f.fly(25.0)
    assert f.core.modes.mission.index == 2
    f.core.start_mission(0, None, "test")
    events = [e.text for e in f.core.ctx.events]
    assert "mode mission restarted (test)" in events
    commands = f.fly(10.0)  # item 0's 10 s count from the last sample before the restart
    assert commands == [2.0] * 79 + [6.0]  # then item 1


def test_the_mission_ends_after_the_last_item():
    """MISSION_START 1..2 flies 6 m then 4 m and holds 4 m, never surfacing (item 3)."""
    f = Flight()
    f.sense()
    f.core.start_mission(1, 2, "test")
    commands = f.fly(40.0)
    assert commands[:80] == [6.0] * 80 and set(commands[80:]) == {4.0}
    assert f.core.modes.mission.finished and f.core.mode is Mode.MISSION


@pytest.mark.parametrize("first, last, reason", [(4, None, r"mission item 4 does not exist \(0..3\)"),
                                                 (2, 1, r"last mission item 1 must be in 2..3"),
                                                 (0, 9, r"last mission item 9 must be in 0..3")])
def test_mission_start_of_items_that_do_not_exist_is_refused(first, last, reason):
    """A first item past the plan, or a last item before the first or past the plan, is refused; the mode stays."""
    f = Flight()
    f.sense()
    with pytest.raises(ModeChangeRefused, match=reason):
        f.core.start_mission(first, last, "test")
    assert f.core.mode is Mode.SURFACE
    f.core.set_mode(Mode.MISSION, "test")
    assert f.core.modes.mission.index == 0  # the refused start left no pending item


def test_a_refused_restart_keeps_the_mission_flying():
    """Flying, a MISSION_START past the plan is refused and the item being flown goes on."""
    f = Flight()
    f.sense()
    f.core.set_mode(Mode.MISSION, "test")
    f.fly(12.0)
    with pytest.raises(ModeChangeRefused, match="restart refused"):
        f.core.start_mission(7, None, "test")
    assert f.core.modes.mission.index == 1 and f.fly(1.0) == [6.0] * 8


def test_set_current_while_flying_jumps_and_otherwise_waits_for_the_next_entry():
    """Flying item 0, current item 2 holds 4 m at once; in SURFACE, current item 1 changes no mode and the next
    MISSION entry starts there."""
    f = Flight()
    f.sense()
    f.core.set_mode(Mode.MISSION, "test")
    f.fly(2.0)
    f.core.set_mission_current(2)
    assert f.fly(9.0) == [4.0] * 72
    f.core.set_mode(Mode.SURFACE, "test")
    f.core.set_mission_current(1)
    assert f.core.mode is Mode.SURFACE
    f.core.set_mode(Mode.MISSION, "test")
    assert f.core.modes.mission.index == 1
    with pytest.raises(OutOfRangeError, match="mission item 4 does not exist"):
        f.core.set_mission_current(4)
    assert f.core.modes.mission.index == 1


def test_a_new_plan_starts_at_item_zero():
    """A current item set before an upload does not carry over to the new plan."""
    f = Flight()
    f.sense()
    f.core.set_mission_current(3)
    f.core.modes.mission.load(PLAN[:2])
    f.core.set_mode(Mode.MISSION, "test")
    assert f.core.modes.mission.index == 0
