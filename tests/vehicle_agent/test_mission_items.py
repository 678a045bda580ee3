"""The mission mode past the handoff: a finite cage-tracking item, then surface, on the linear plant."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest

from cagetrack.mission import MissionItem
from cagetrack.modes import Mode
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant
from tests.protocol.conftest import from_gcs, from_sim
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import Event, SensorSample
from vehicle_agent.core import VehicleCore
from vehicle_agent.modes.surface import SURFACED_M

DT_S = 0.125
HOLD_S, TRACK_S = 30.0, 20.0
PLAN = (MissionItem("hold_depth", HOLD_S, 3.0), MissionItem("track_cage", TRACK_S), MissionItem("surface"))


def cage_m(t_s: float) -> float:
    """The cage of the sea trial: 3 m mean, 0.5 m amplitude, 20 s period."""
    return 3.0 + 0.5 * math.sin(2 * math.pi * t_s / 20.0)


@dataclass
class Flight:
    """Per step k (t = k DT_S): the mission item index, mode, controller and the plant's true depth."""

    index: list[int] = field(default_factory=list)
    mode: list[Mode] = field(default_factory=list)
    controller: list[str] = field(default_factory=list)
    command_m: list[float | None] = field(default_factory=list)
    depth_m: list[float] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)


def fly(plan: tuple[MissionItem, ...], duration_s: float, start_depth_m: float = 0.0) -> Flight:
    """Fly ``plan`` in MISSION from t = 0 on the ARIES linear plant (no noise), the cage relayed each step."""
    core = VehicleCore()
    core.modes.mission.plan = plan
    plant = LinearPlant(load_coefficients("aries"), DT_S, start_depth_m)
    f = Flight()
    for k in range(int(round(duration_s / DT_S))):
        t = k * DT_S
        core.push_setpoint(CageSetpoint(cage_m(t), 0.0, t))
        core.sense(SensorSample(t, plant.depth_m, float(plant.x[2]), float(plant.x[1]), plant.depth_rate_m_s))
        if k == 0:
            core.set_mode(Mode.MISSION, "test")
        res = core.control()
        out = res.output
        # the error-space tracker reports its compensator states, the sliding mode its sigma
        f.controller.append("es" if out.xcom1 is not None else "smc" if out.sigma is not None else "none")
        f.index.append(core.modes.mission.index)
        f.mode.append(res.mode)
        f.command_m.append(out.command_m)
        f.depth_m.append(plant.depth_m)
        f.events.extend(res.events)
        plant.step(res.planes_rad)
    return f


@pytest.fixture(scope="module")
def flight() -> Flight:
    """Hold 3 m for 30 s, track the cage for 20 s, surface: 120 s."""
    return fly(PLAN, 120.0)


def changes(seq: list) -> list[tuple[int, object]]:
    """(step, new value) at each change of ``seq``, the first value at step 0 included."""
    return [(k, v) for k, v in enumerate(seq) if k == 0 or v != seq[k - 1]]


def test_item_sequence_and_change_steps(flight):
    """The items run 0, 1, 2 and change exactly at steps 240 (30 s) and 400 (50 s), all in MISSION."""
    assert changes(flight.index) == [(0, 0), (240, 1), (400, 2)]
    assert set(flight.mode) == {Mode.MISSION}


def test_controller_of_each_item(flight):
    """Hold and surface fly the sliding mode (to 3 m, then to 0 m); cage tracking flies the tracker (the product's:
    its command is its estimate of the cage, within 1 cm of the relayed depth)."""
    assert changes(flight.controller) == [(0, "smc"), (240, "es"), (400, "smc")]
    assert all(c == 3.0 for c in flight.command_m[:240])
    assert all(c == pytest.approx(cage_m(k * DT_S), abs=0.01)
               for k, c in enumerate(flight.command_m[240:400], start=240))
    assert all(c == 0.0 for c in flight.command_m[400:])


def test_surface_item_brings_the_vehicle_up(flight):
    """The surface item drives the true depth from near the cage up to the surface and keeps it there."""
    assert flight.depth_m[399] > 2.0  # still near the cage when the surface item starts
    surfaced = next(k for k in range(400, len(flight.depth_m)) if flight.depth_m[k] < SURFACED_M)
    assert surfaced * DT_S < 100.0
    assert all(abs(d) < SURFACED_M for d in flight.depth_m[-80:])  # the last 10 s at the top


def test_events_at_each_item_change(flight):
    """Each item change says so at its own time: item 0 at 0 s, handoff and item 1 at 30 s, item 2 at 50 s."""
    mission = [(e.t_s, e.kind, e.text) for e in flight.events if e.kind in ("mission", "handoff")]
    assert mission == [
        (0.0, "mission", "mission item 0: hold_depth to 3 m"),
        (30.0, "handoff", "handoff: depth hold -> cage tracking at t = 30.000 s into the mission"),
        (30.0, "mission", "mission item 1: track_cage"),
        (50.0, "mission", "mission item 2: surface"),
    ]
    # the surface item is the last, without an end: the mission never says it is complete
    assert not any("complete" in e.text for e in flight.events)


def test_finite_last_item_completes_and_holds():
    """A plan whose last item ends says "mission complete" once, at its end, and keeps flying that item."""
    f = fly((MissionItem("hold_depth", 5.0, 2.0), MissionItem("surface", 10.0)), 25.0, start_depth_m=2.0)
    assert changes(f.index) == [(0, 0), (40, 1)]
    done = [e.t_s for e in f.events if e.kind == "mission" and "complete" in e.text]
    assert done == [15.0]
    assert all(c == 0.0 for c in f.command_m[40:])
    assert f.depth_m[-1] < SURFACED_M


class Capture:
    """A link that keeps what the agent sends (packed, so each frame carries its sender as on a wire)."""

    def __init__(self) -> None:
        from cagetrack import messages as mm

        self.sent: list = []
        self._mav = mm.new_mav(mm.VEHICLE_SYSID, mm.VEHICLE_COMPID)

    def send(self, msg) -> None:
        msg.pack(self._mav)
        self.sent.append(msg)

    def send_all(self, msgs) -> None:
        for m in msgs:
            self.send(m)


def test_ground_sees_mission_current_and_texts_at_each_item_change():
    """Over MAVLink the agent sends MISSION_CURRENT 0, 1, 2 (of 3) and the item texts at the steps the items change."""
    from cagetrack import messages as mm
    from vehicle_agent.node import AgentNode

    core = VehicleCore()
    core.modes.mission.plan = PLAN
    hil, ground = Capture(), Capture()
    node = AgentNode({"hil": hil, "ground": ground}, None, core, lockstep=False, start_mode=Mode.MISSION)
    plant = LinearPlant(load_coefficients("aries"), DT_S, 0.0)
    current: list[tuple[int, int, int]] = []
    texts: list[tuple[int, str]] = []
    assembler = mm.StatusTextAssembler()  # long texts come in 50-byte chunks
    for k in range(int(60.0 / DT_S)):
        t = k * DT_S
        seen = len(ground.sent)
        node.handle("ground", from_gcs(mm.setpoint_msg(1, cage_m(t), 0.0, t)))
        for f in mm.hil_sensor_msgs(t, plant.depth_m, float(plant.x[2]), float(plant.x[1]), plant.depth_rate_m_s):
            node.handle("hil", from_sim(f))
        current += [(k, m.seq, m.total) for m in ground.sent[seen:] if m.get_type() == "MISSION_CURRENT"]
        texts += [(k, st.text) for m in ground.sent[seen:] if m.get_type() == "STATUSTEXT"
                  for st in assembler.add(m)]
        reply = hil.sent[-1]
        assert reply.get_type() == "HIL_ACTUATOR_CONTROLS" and reply.time_usec == mm.us(t)
        plant.step(mm.decode_actuator(reply)[1])
    assert current == [(0, 0, 3), (240, 1, 3), (400, 2, 3)]
    items = [(k, s) for k, s in texts if s.startswith(("mission item", "handoff"))]
    assert items == [(0, "mission item 0: hold_depth to 3 m"),
                     (240, "handoff: depth hold -> cage tracking at t = 30.000 s into the mission"),
                     (240, "mission item 1: track_cage"), (400, "mission item 2: surface")]
