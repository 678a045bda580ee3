"""pymavlink's own mavutil, as an outside ground station, talks to the running vehicle agent."""

from __future__ import annotations

import time

import pytest
from pymavlink import mavutil, mavwp

from cagetrack.mission import MISSION_DIR
from tests.protocol.conftest import recv as _recv
from vehicle_agent.params import SPECS

MISSION = MISSION_DIR / "sea-trial.waypoints"


@pytest.fixture
def client(mavutil_ground):
    """Agent + sim bridge in real time; the agent's ground link points at a mavutil udpin."""
    return mavutil_ground


@pytest.mark.timeout(120)
def test_heartbeat_params_mode_and_mission(client):
    """mavutil sees AUTO, lists and sets parameters, switches mode, uploads and reads back a mission."""
    m, system = client
    assert m.wait_heartbeat(timeout=20) is not None
    assert m.target_system == 1
    hb = _recv(m, "HEARTBEAT", 20, lambda h: h.get_srcSystem() == 1 and mavutil.mode_string_v10(h) == "AUTO")
    assert hb is not None and hb.type == mavutil.mavlink.MAV_TYPE_SUBMARINE
    assert m.flightmode == "AUTO"

    # list: every tunable exactly once
    m.param_fetch_all()
    names = {}
    end = time.monotonic() + 120  # a guard: the loop ends once every parameter is in
    while len(names) < len(SPECS) and time.monotonic() < end:
        p = _recv(m, "PARAM_VALUE", 1.0)
        if p is not None:
            names[p.param_id] = p.param_value
    assert set(names) == {s.name for s in SPECS}
    assert names["PLANES_LIM_RAD"] == pytest.approx(0.4)

    # set: accepted, then refused (old value kept, reason as STATUSTEXT)
    m.param_set_send("ES_GATE_M", 0.5)
    p = _recv(m, "PARAM_VALUE", 30, lambda p: p.param_id == "ES_GATE_M")
    assert p is not None and p.param_value == pytest.approx(0.5)
    m.param_set_send("PLANES_LIM_RAD", 5.0)
    seen = {}
    end = time.monotonic() + 60  # a guard: the loop ends once both are seen
    while len(seen) < 2 and time.monotonic() < end:
        msg = _recv(m, ["PARAM_VALUE", "STATUSTEXT"], 1.0,
                    lambda x: "PLANES_LIM_RAD" in getattr(x, "text", getattr(x, "param_id", "")))
        if msg is not None:
            seen.setdefault(msg.get_type(), msg)
    assert seen["PARAM_VALUE"].param_value == pytest.approx(0.4)
    assert "refused, kept 0.4" in seen["STATUSTEXT"].text

    # mode by name through mavutil's own set_mode (COMMAND_LONG DO_SET_MODE)
    m.set_mode("ALT_HOLD")
    ack = _recv(m, "COMMAND_ACK", 30)
    assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    assert _recv(m, "HEARTBEAT", 30,
                 lambda h: h.get_srcSystem() == 1 and mavutil.mode_string_v10(h) == "ALT_HOLD")

    # mission upload with the standard handshake; the first request is ignored on purpose
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(MISSION)) == 3
    m.mav.mission_count_send(1, 1, loader.count(), mavutil.mavlink.MAV_MISSION_TYPE_MISSION)
    first = _recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST"], 30)
    assert first is not None and first.seq == 0
    retry = _recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST"], 30)
    assert retry is not None and retry.seq == 0  # re-requested after its timeout
    seq = 0
    while True:
        wp = loader.wp(seq)
        m.mav.mission_item_int_send(1, 1, seq, wp.frame, wp.command, wp.current, wp.autocontinue, wp.param1,
                                    wp.param2, wp.param3, wp.param4, int(wp.x), int(wp.y), wp.z,
                                    mavutil.mavlink.MAV_MISSION_TYPE_MISSION)
        msg = _recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 30)
        assert msg is not None
        if msg.get_type() == "MISSION_ACK":
            break
        seq = msg.seq
    assert msg.type == mavutil.mavlink.MAV_MISSION_ACCEPTED and seq == 2

    # read it back
    m.mav.mission_request_list_send(1, 1)
    count = _recv(m, "MISSION_COUNT", 30)
    assert count is not None and count.count == 3
    got = []
    for i in range(3):
        m.mav.mission_request_int_send(1, 1, i)
        it = _recv(m, "MISSION_ITEM_INT", 30, lambda x, i=i: x.seq == i)
        got.append((it.command, it.param1, it.param2, it.z))
    assert got == [(19, 40.0, 0.0, 3.0), (92, 1.0, 110.0, 0.0), (20, 0.0, 0.0, 0.0)]

    # the uploaded plan is what MISSION flies
    m.set_mode("AUTO")
    st = _recv(m, "STATUSTEXT", 30, lambda s: s.text.startswith("mission item 0"))
    assert st is not None and "hold_depth to 3 m" in st.text
    assert system.alive("agent") and system.alive("sim")
