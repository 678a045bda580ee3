"""Who may send what, in process: the agent's node fed frames from the ground station, the sim bridge and strangers.

Each frame is packed by the sender's own MAVLink encoder, so its header names the sender as on the wire.
"""

from __future__ import annotations

import pytest

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError
from cagetrack.mission import MissionItem, item_msg
from cagetrack.modes import Mode
from tests.protocol.conftest import Capture, from_gcs, from_sim, sent_by
from vehicle_agent.core import VehicleCore
from vehicle_agent.node import AgentNode

mav = mm.mav
DT_S = 0.125
STRANGER = (200, 1)


def _node(start: Mode = Mode.DEPTH_HOLD, **params: float) -> tuple[AgentNode, Capture, Capture]:
    hil, ground = Capture(), Capture()
    core = VehicleCore()
    for name, value in params.items():
        core.set_param(name, value)
    node = AgentNode({"hil": hil, "ground": ground}, None, core, lockstep=False, start_mode=start)
    return node, hil, ground


def _step(node: AgentNode, k: int, depth_m: float = 3.0) -> None:
    for f in mm.hil_sensor_msgs(k * DT_S, depth_m, 0.0, 0.0, 0.0):
        node.handle("hil", from_sim(f))


def _stranger(msg):
    return sent_by(msg, *STRANGER)


def _of(link: Capture, kind: str) -> list:
    return [m for m in link.sent if m.get_type() == kind]


def _texts(ground: Capture) -> list[str]:
    asm = mm.StatusTextAssembler()  # texts beyond 50 bytes come in chunks
    return [st.text for m in _of(ground, "STATUSTEXT") for st in asm.add(m)]


def _feed(node: AgentNode, link: str, msg) -> None:
    """As the node's loop hands a frame over: a refusal raised by a handler is reported, never fatal."""
    try:
        node.handle(link, msg)
    except CagetrackError as exc:
        node._refused(msg, exc)


def _mode_command(custom_mode: int, form: str = "long"):
    if form == "int":
        return mav.MAVLink_command_int_message(1, 1, 0, mav.MAV_CMD_DO_SET_MODE, 0, 0,
                                               mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, 0, 0, 0, 0, 0)
    if form == "set_mode":
        return mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
    return mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                            custom_mode, 0, 0, 0, 0, 0)


@pytest.mark.parametrize("form", ["long", "int", "set_mode"])
def test_a_strangers_mode_command_is_denied_to_it_and_changes_nothing(form):
    """DO_SET_MODE (COMMAND_LONG or COMMAND_INT) or SET_MODE from system 200: COMMAND_ACK DENIED addressed to 200/1,
    the mode stays, a text names the stranger; the ground station's own command is then obeyed and credited to it."""
    node, _, ground = _node()
    _step(node, 0)
    node.handle("ground", _stranger(_mode_command(int(Mode.SURFACE), form)))
    (ack,) = _of(ground, "COMMAND_ACK")
    assert (ack.command, ack.result) == (mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_DENIED)
    assert (ack.target_system, ack.target_component) == STRANGER
    assert node.core.mode is Mode.DEPTH_HOLD
    assert any("from system 200 component 1 on the ground link: not the ground station (SYSID_MYGCS 255)" in t
               for t in _texts(ground))
    assert node.refused_by_kind == {f"sender ground {_mode_command(9, form).get_type()}": 1}
    node.handle("ground", from_gcs(_mode_command(int(Mode.SURFACE), form)))
    assert node.core.mode is Mode.SURFACE
    assert _of(ground, "COMMAND_ACK")[-1].result == mav.MAV_RESULT_ACCEPTED
    credit = [t for t in _texts(ground) if "-> surface" in t]
    assert credit and "(ground station 255/190 " in credit[0] and "200" not in credit[0]


def test_a_strangers_param_set_and_reads_get_permission_denied_and_no_value():
    """PARAM_SET DEPTH_MAX_M = 200 from a stranger: PARAM_ERROR PERMISSION_DENIED to it, no PARAM_VALUE, the value
    kept; its PARAM_REQUEST_LIST gets no values either (each would go to the ground station's link)."""
    node, _, ground = _node()
    node.handle("ground", _stranger(mav.MAVLink_param_set_message(1, 1, b"DEPTH_MAX_M", 200.0,
                                                                  mav.MAV_PARAM_TYPE_REAL32)))
    node.handle("ground", _stranger(mav.MAVLink_param_request_list_message(1, 1)))
    assert node.core.ctx.params["DEPTH_MAX_M"] == 20.0
    assert not _of(ground, "PARAM_VALUE")
    errors = _of(ground, "PARAM_ERROR")
    assert [(e.target_system, e.target_component, e.error) for e in errors] == \
        [(*STRANGER, mav.MAV_PARAM_ERROR_PERMISSION_DENIED)] * 2
    assert errors[0].param_id == "DEPTH_MAX_M"


def test_the_ground_station_identity_is_a_parameter():
    """SYSID_MYGCS 250 and SYSID_MYGCS_COMP 190: 250/190 is obeyed; 255/190 and 250/0 are then strangers."""
    node, _, ground = _node(SYSID_MYGCS=250, SYSID_MYGCS_COMP=190)
    _step(node, 0)
    for src in ((255, 190), (250, 0)):
        node.handle("ground", sent_by(_mode_command(int(Mode.SURFACE)), *src))
        assert _of(ground, "COMMAND_ACK")[-1].result == mav.MAV_RESULT_DENIED
    assert node.core.mode is Mode.DEPTH_HOLD
    node.handle("ground", sent_by(_mode_command(int(Mode.SURFACE)), 250, 190))
    assert node.core.mode is Mode.SURFACE


def test_a_strangers_mission_frames_are_denied_and_its_items_never_touch_the_upload():
    """During the ground station's upload a stranger's MISSION_COUNT and item get MISSION_ACK DENIED (to it); a FENCE
    item from the station itself gets UNSUPPORTED (type FENCE); the upload completes with the station's items; a
    FENCE clear keeps the plan."""
    node, _, ground = _node()
    plan = (MissionItem("hold_depth", 5.0, 2.0), MissionItem("surface"))
    node.handle("ground", from_gcs(mav.MAVLink_mission_count_message(1, 1, 2, mav.MAV_MISSION_TYPE_MISSION)))
    node.handle("ground", _stranger(mav.MAVLink_mission_count_message(1, 1, 1, mav.MAV_MISSION_TYPE_MISSION)))
    node.handle("ground", _stranger(item_msg(MissionItem("hold_depth", 30.0, 15.0), 0, 1, 1)))
    fence = item_msg(MissionItem("hold_depth", 30.0, 15.0), 0, 1, 1)
    fence.mission_type = mav.MAV_MISSION_TYPE_FENCE
    _feed(node, "ground", from_gcs(fence))
    acks = [(a.target_system, a.target_component, a.type, a.mission_type) for a in _of(ground, "MISSION_ACK")]
    assert acks == [(*STRANGER, mav.MAV_MISSION_DENIED, 0), (*STRANGER, mav.MAV_MISSION_DENIED, 0),
                    (255, 190, mav.MAV_MISSION_UNSUPPORTED, mav.MAV_MISSION_TYPE_FENCE)]
    assert node.upload is not None and node.upload.items == [] and node.upload.next_seq == 0
    for seq, it in enumerate(plan):
        node.handle("ground", from_gcs(item_msg(it, seq, 1, 1)))
    assert _of(ground, "MISSION_ACK")[-1].type == mav.MAV_MISSION_ACCEPTED
    assert node.core.modes.mission.current_plan(node.core.ctx) == plan
    _feed(node, "ground", from_gcs(mav.MAVLink_mission_clear_all_message(1, 1, mav.MAV_MISSION_TYPE_FENCE)))
    assert _of(ground, "MISSION_ACK")[-1].type == mav.MAV_MISSION_UNSUPPORTED
    assert node.core.modes.mission.current_plan(node.core.ctx) == plan


def test_one_far_future_setpoint_cannot_hold_the_cage_target():
    """A setpoint stamped 2^32 - 1 ms (or 3 s ahead), even with the ground station's ids, is refused; the real
    setpoints after it are the target. Before the wrap-around reading it would be 49.7 days ahead."""
    node, _, ground = _node()
    for k in range(4):
        t = k * DT_S
        node.handle("ground", from_gcs(mm.setpoint_msg(1, 3.0, 0.0, t)))
        _step(node, k)
        if k == 1:
            _feed(node, "ground", from_gcs(mm.setpoint_msg(1, 8.0, 0.0, (2**32 - 1) / 1e3)))
        if k == 2:
            _feed(node, "ground", from_gcs(mm.setpoint_msg(1, 8.0, 0.0, t + 3.0)))
    latest = node.core.ctx.cage.latest
    assert latest is not None and (latest.depth_m, latest.stamp_s) == (3.0, 3 * DT_S)
    texts = _texts(ground)
    assert any("before the vehicle's time began" in t for t in texts)
    assert any("ahead of the vehicle's time (SP_AHEAD_S 0.5 s)" in t for t in texts)


def test_a_setpoint_before_any_sensor_step_is_dropped_quietly_when_ahead():
    """No vehicle time yet: a setpoint stamped near 0 is taken; one from 1000 s is dropped (counted, no text)."""
    node, _, ground = _node()
    node.handle("ground", from_gcs(mm.setpoint_msg(1, 8.0, 0.0, 1000.0)))
    assert node.setpoints_early == 1 and node.core.ctx.cage.latest is None and not _texts(ground)
    node.handle("ground", from_gcs(mm.setpoint_msg(1, 3.0, 0.0, 0.0)))
    assert node.core.ctx.cage.latest is not None


def test_hil_frames_from_anyone_but_the_sensor_driver_are_refused_unanswered():
    """A sensor step from system 200 (or from component 99 of this system) gets no planes and is no step; a GCS
    heartbeat from a stranger keeps no ground failsafe quiet."""
    node, hil, _ = _node()
    for src in ((200, mm.SIM_COMPID), (1, 99)):
        for f in mm.hil_sensor_msgs(0.0, 3.0, 0.0, 0.0, 0.0):
            node.handle("hil", sent_by(f, *src))
    assert not _of(hil, "HIL_ACTUATOR_CONTROLS") and node.steps == 0 and node.last_hil_wall is None
    assert node.refused_by_kind["sender hil HIL_SENSOR"] == 2
    node.handle("ground", _stranger(mm.heartbeat_other(mav.MAV_TYPE_GCS)))
    assert node.last_ground_wall is None
    node.handle("ground", from_gcs(mm.heartbeat_other(mav.MAV_TYPE_GCS)))
    assert node.last_ground_wall is not None
    _step(node, 0)
    assert node.steps == 1


def test_the_hil_link_takes_only_the_sensor_driver_as_its_peer():
    """The node sets its HIL link's peer filter: a stranger's frame does not pass it, the sim bridge's does."""
    node, hil, _ = _node()
    flt = hil.peer_filter  # type: ignore[attr-defined]
    assert not flt(_stranger(mm.heartbeat_other(mav.MAV_TYPE_GENERIC)))
    assert flt(from_sim(mm.heartbeat_other(mav.MAV_TYPE_GENERIC)))


def test_refusal_texts_are_limited_to_a_burst_then_one_a_second():
    """A thousand refused frames of one kind from a stranger cost at most the burst of texts (5) in one instant."""
    node, _, ground = _node()
    for _ in range(1000):
        node.handle("ground", _stranger(_mode_command(int(Mode.SURFACE))))
    assert len(_of(ground, "COMMAND_ACK")) == 1000  # the replies the protocol asks for, each time
    assert len([t for t in _texts(ground) if "not the ground station" in t]) <= AgentNode.TEXT_BURST
    assert node.refused_by_kind == {"sender ground COMMAND_LONG": 1000} and node.refused == 1000


def test_in_lockstep_a_far_future_setpoint_is_never_kept_for_a_later_step():
    """Lockstep keeps setpoints for the steps to come; one stamped 2^32 - 1 ms or 1 h ahead is refused, not kept,
    and the steps take the ground station's real setpoints."""
    hil, ground = Capture(), Capture()
    node = AgentNode({"hil": hil, "ground": ground}, None, VehicleCore(), lockstep=True, start_mode=Mode.DEPTH_HOLD)
    for k in range(3):
        t = k * DT_S
        _feed(node, "ground", from_gcs(mm.setpoint_msg(1, 8.0, 0.0, (2**32 - 1) / 1e3)))
        _feed(node, "ground", from_gcs(mm.setpoint_msg(1, 8.0, 0.0, t + 3600.0)))
        node.handle("ground", from_gcs(mm.setpoint_msg(1, 3.0, 0.0, t)))
        _step(node, k)
    assert node.steps == 3 and node.setpoints == {}
    latest = node.core.ctx.cage.latest
    assert latest is not None and (latest.depth_m, latest.stamp_s) == (3.0, 2 * DT_S)
    assert node.refused_by_kind["refused SET_POSITION_TARGET_LOCAL_NED"] == 5 and node.setpoints_early == 1  # (t = 0)
