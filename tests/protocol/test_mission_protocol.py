"""The mission protocol's error paths, vehicle side: a real agent process, pymavlink's mavutil as the ground station.

Every refusal must leave the plan on the vehicle as it was: each test uploads a known plan
first and downloads it again after the refusal.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from cagetrack import messages as mm
from cagetrack.mission import MissionItem, item_msg
from gcs.station.launch import free_port, stop_processes

mav = mavutil.mavlink
KNOWN = (MissionItem("hold_depth", 12.0, 4.0), MissionItem("track_cage", 30.0), MissionItem("surface"))


def _row(item: MissionItem) -> tuple:
    """What a downloaded MISSION_ITEM_INT of ``item`` carries: (command, param1, param2, z)."""
    m = item_msg(item, 0)
    return (m.command, m.param1, m.param2, m.z)


@pytest.fixture(scope="module")
def agent(tmp_path_factory):
    """A vehicle agent alone (no sim bridge: the mission protocol needs none), its ground link on a mavutil udpin."""
    out = tmp_path_factory.mktemp("mission")
    port, base = free_port(), free_port(11)
    log = open(out / "agent.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "agent", "--link", f"udp:127.0.0.1:{base}",
                             "--ground", f"udpout:127.0.0.1:{port}", "--startup-timeout", "900"],
                            stdout=log, stderr=log, stdin=subprocess.DEVNULL, text=True)
    log.close()
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        assert m.wait_heartbeat(timeout=60) is not None, (out / "agent.log").read_text()
        yield Ground(m), proc, out / "agent.log"
    finally:
        m.close()
        stop_processes([proc])


class Ground:
    """A mavutil connection whose STATUSTEXTs are kept, joined from their chunks, while other frames are awaited."""

    def __init__(self, conn) -> None:
        self.conn = conn
        self.mav = conn.mav
        self.texts: list[str] = []
        self.taken: list = []  # every frame received since the last drain, whatever was awaited
        self._assembler = mm.StatusTextAssembler()

    def _take(self, msg) -> None:
        self.taken.append(msg)
        if msg.get_type() == "STATUSTEXT":
            self.texts += [t.text for t in self._assembler.add(msg)]

    def recv(self, types, timeout_s: float = 10.0, cond=lambda msg: True):
        """The first frame of ``types`` for which ``cond`` holds within ``timeout_s``; None if none."""
        types = [types] if isinstance(types, str) else list(types)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            self._take(msg)
            if msg.get_type() in types and cond(msg):
                return msg
        return None

    def said(self, needle: str, timeout_s: float = 10.0) -> str | None:
        """The first text so far (or within ``timeout_s``) containing ``needle``."""
        end = time.monotonic() + timeout_s
        while True:
            hit = next((t for t in self.texts if needle in t), None)
            if hit is not None or time.monotonic() > end:
                return hit
            self.recv("STATUSTEXT", 0.2)

    def sent_before_a_later_answer(self, types, guard_s: float = 120.0) -> list:
        """The frames of ``types`` the vehicle sent since the last drain and before it answers a parameter read
        sent now (frames an earlier wait passed over included).

        The agent handles its ground link's frames in order, so whatever it was going to send in
        answer to the frames before comes first: an absence shown by an order, not a wall-clock wait.
        """
        types = [types] if isinstance(types, str) else list(types)
        self.mav.param_request_read_send(1, 1, b"ES_GATE_M", -1)
        end = time.monotonic() + guard_s  # only a guard against a hang
        while time.monotonic() < end:
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            self._take(msg)
            if msg.get_type() == "PARAM_VALUE" and mm.param_id(msg) == "ES_GATE_M":
                return [f for f in self.taken if f.get_type() in types]
        raise AssertionError(f"waited {guard_s:.0f} s (a guard) for the answer to a parameter read")

    def drain(self) -> None:
        """Drop what the agent sent before (heartbeats, texts of an earlier test)."""
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            self._take(msg)
        self.texts.clear()
        self.taken.clear()


def recv(m: Ground, types, timeout_s: float = 10.0, cond=lambda msg: True):
    return m.recv(types, timeout_s, cond)


def drain(m: Ground) -> None:
    m.drain()


def text(m: Ground, needle: str, timeout_s: float = 10.0) -> str | None:
    """The first text containing ``needle``."""
    return m.said(needle, timeout_s)


def send_item(m, msg) -> None:
    m.mav.send(msg)


def upload(m, items, target=(1, 1)) -> int:
    """Upload ``items`` answering each request; the MISSION_ACK type."""
    drain(m)
    m.mav.mission_count_send(*target, len(items), mav.MAV_MISSION_TYPE_MISSION)
    while True:
        msg = recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 10)
        assert msg is not None, "no answer to the upload"
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        send_item(m, item_msg(items[msg.seq], msg.seq, *target))


def download(m) -> list[tuple]:
    """The plan on the vehicle as (command, param1, param2, z) per item, read with the standard handshake."""
    drain(m)
    m.mav.mission_request_list_send(1, 1)
    count = recv(m, "MISSION_COUNT", 10)
    assert count is not None
    rows = []
    for seq in range(count.count):
        m.mav.mission_request_int_send(1, 1, seq)
        it = recv(m, "MISSION_ITEM_INT", 10, lambda x, seq=seq: x.seq == seq)
        assert it is not None, f"item {seq} not sent"
        rows.append((it.command, it.param1, it.param2, it.z))
    return rows


@pytest.fixture
def vehicle(agent):
    """The agent with the known plan uploaded and read back."""
    m, proc, log = agent
    assert upload(m, KNOWN) == mav.MAV_MISSION_ACCEPTED
    assert download(m) == [_row(i) for i in KNOWN]
    yield m, log
    assert proc.poll() is None, log.read_text()  # no refusal ever stops the agent


@pytest.mark.timeout(180)
@pytest.mark.parametrize("count, result", [(0, mav.MAV_MISSION_INVALID), (65, mav.MAV_MISSION_NO_SPACE),
                                           (1000, mav.MAV_MISSION_NO_SPACE)])
def test_count_out_of_range_refused(vehicle, count, result):
    """A MISSION_COUNT of 0 is INVALID and one above 64 is NO_SPACE, said in a text, no item requested."""
    m, _ = vehicle
    drain(m)
    m.mav.mission_count_send(1, 1, count, mav.MAV_MISSION_TYPE_MISSION)
    msg = recv(m, ["MISSION_ACK", "MISSION_REQUEST_INT", "MISSION_REQUEST"], 10)
    assert msg is not None and msg.get_type() == "MISSION_ACK" and msg.type == result
    assert text(m, f"mission of {count} items refused (1..64)") is not None
    assert download(m) == [_row(i) for i in KNOWN]


@pytest.mark.timeout(180)
def test_sixty_four_items_accepted(vehicle):
    """64 items, the most the vehicle takes, upload and read back whole."""
    m, _ = vehicle
    plan = [MissionItem("hold_depth", 1.0 + k, 1.0 + k % 10) for k in range(63)] + [MissionItem("surface")]
    assert upload(m, plan) == mav.MAV_MISSION_ACCEPTED
    assert download(m) == [_row(i) for i in plan]


@pytest.mark.timeout(180)
def test_item_out_of_sequence_is_re_requested(vehicle):
    """An item sent out of sequence is not taken: the expected one is requested again, and the upload completes."""
    m, _ = vehicle
    new = (MissionItem("hold_depth", 5.0, 2.0), MissionItem("surface"))
    drain(m)
    m.mav.mission_count_send(1, 1, 2, mav.MAV_MISSION_TYPE_MISSION)
    first = recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST"], 10)
    assert first is not None and first.seq == 0
    send_item(m, item_msg(new[1], 1, 1, 1))  # seq 1 while 0 is wanted
    again = recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 10)
    assert again is not None and again.get_type() == "MISSION_REQUEST_INT" and again.seq == 0
    for seq in (0, 1):
        send_item(m, item_msg(new[seq], seq, 1, 1))
        nxt = recv(m, ["MISSION_REQUEST_INT", "MISSION_ACK"], 10,
                   lambda x, seq=seq: x.get_type() == "MISSION_ACK" or x.seq != seq)  # resends of seq are fine
        assert nxt is not None
    assert nxt.get_type() == "MISSION_ACK" and nxt.type == mav.MAV_MISSION_ACCEPTED
    assert download(m) == [_row(i) for i in new]


def _upload_with_bad_second_item(m, bad) -> tuple[int, object]:
    """Upload [good, ``bad``]; the MISSION_ACK type and the requests seen after the bad item (None if none)."""
    drain(m)
    m.mav.mission_count_send(1, 1, 2, mav.MAV_MISSION_TYPE_MISSION)
    assert recv(m, "MISSION_REQUEST_INT", 10, lambda r: r.seq == 0) is not None
    send_item(m, item_msg(MissionItem("hold_depth", 5.0, 2.0), 0, 1, 1))
    assert recv(m, "MISSION_REQUEST_INT", 10, lambda r: r.seq == 1) is not None
    send_item(m, bad)
    ack = recv(m, "MISSION_ACK", 10)
    assert ack is not None
    return ack.type


def _waypoint(seq: int):
    """A MAV_CMD_NAV_WAYPOINT item: a command this vehicle does not fly."""
    v2 = mm.mavlink  # the MAVLink 2 common dialect (with mission_type), as item_msg builds its items
    return v2.MAVLink_mission_item_int_message(1, 1, seq, v2.MAV_FRAME_LOCAL_NED, v2.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                               0.0, 0.0, 0.0, 0.0, 0, 0, 3.0, v2.MAV_MISSION_TYPE_MISSION)


@pytest.mark.timeout(180)
def test_unsupported_command_refused(vehicle):
    """An item whose command is not one of ours refuses the upload, naming the command, plan unchanged."""
    m, _ = vehicle
    result = _upload_with_bad_second_item(m, _waypoint(1))
    assert result in (mav.MAV_MISSION_UNSUPPORTED, mav.MAV_MISSION_INVALID)
    assert text(m, f"mission command {mav.MAV_CMD_NAV_WAYPOINT} not supported") is not None
    assert download(m) == [_row(i) for i in KNOWN]


@pytest.mark.timeout(180)
def test_unsupported_command_is_acked_unsupported(vehicle):
    """The refusal of an item with an unknown command is MAV_MISSION_UNSUPPORTED, the protocol's code for it."""
    m, _ = vehicle
    assert _upload_with_bad_second_item(m, _waypoint(1)) == mav.MAV_MISSION_UNSUPPORTED


@pytest.mark.timeout(180)
@pytest.mark.parametrize("depth_m", [25.0, -1.0])
def test_depth_outside_the_limits_refused(vehicle, depth_m):
    """A hold depth below DEPTH_MAX_M or above the surface refuses the upload (INVALID), the plan unchanged."""
    m, _ = vehicle
    result = _upload_with_bad_second_item(m, item_msg(MissionItem("hold_depth", 5.0, depth_m), 1, 1, 1))
    # z is MISSION_ITEM_INT's param7: INVALID_PARAM7 would be as right as the generic INVALID
    assert result in (mav.MAV_MISSION_INVALID, mav.MAV_MISSION_INVALID_PARAM7)
    assert text(m, "outside the depth limits") is not None
    assert download(m) == [_row(i) for i in KNOWN]


@pytest.mark.timeout(180)
def test_stalled_upload_times_out(vehicle):
    """An upload that stops answering is re-requested MISSION_RETRIES times, then CANCELLED; the plan unchanged."""
    from vehicle_agent.node import AgentNode

    m, log = vehicle
    drain(m)
    m.mav.mission_count_send(1, 1, 2, mav.MAV_MISSION_TYPE_MISSION)
    assert recv(m, "MISSION_REQUEST_INT", 10, lambda r: r.seq == 0) is not None
    send_item(m, item_msg(MissionItem("hold_depth", 5.0, 2.0), 0, 1, 1))
    requests = 0
    end = time.monotonic() + 60  # MISSION_RETRIES x MISSION_TIMEOUT_S is 5 s; slack for a loaded machine
    ack = None
    while time.monotonic() < end and ack is None:
        msg = recv(m, ["MISSION_REQUEST_INT", "MISSION_ACK"], 1.0)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ACK":
            ack = msg
        else:
            assert msg.seq == 1
            requests += 1
    assert ack is not None and ack.type == mav.MAV_MISSION_OPERATION_CANCELLED
    assert requests == 1 + AgentNode.MISSION_RETRIES
    assert "mission upload timed out waiting for item 1" in log.read_text()
    # a late item after the cancel is no upload any more
    send_item(m, item_msg(MissionItem("surface"), 1, 1, 1))
    assert text(m, "without an upload in progress") is not None
    assert download(m) == [_row(i) for i in KNOWN]


@pytest.mark.timeout(180)
def test_item_outside_an_upload_gets_a_mission_ack_error(vehicle):
    """A MISSION_ITEM_INT (or a legacy MISSION_ITEM) with no upload in progress is answered MISSION_ACK ERROR, to
    its sender, with a text saying why, and changes nothing."""
    m, _ = vehicle
    v2 = mm.mavlink
    legacy = v2.MAVLink_mission_item_message(1, 1, 0, v2.MAV_FRAME_LOCAL_NED, v2.MAV_CMD_NAV_LOITER_TIME, 0, 1,
                                             5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0, v2.MAV_MISSION_TYPE_MISSION)
    for item in (item_msg(MissionItem("surface"), 0, 1, 1), legacy):  # item 0: not the last of KNOWN
        drain(m)
        send_item(m, item)
        ack = recv(m, "MISSION_ACK", 10)
        assert ack is not None and ack.type == mav.MAV_MISSION_ERROR
        assert (ack.target_system, ack.target_component) == (255, 190)
        assert text(m, f"{item.get_type()} without an upload in progress") is not None
    assert download(m) == [_row(i) for i in KNOWN]


@pytest.mark.timeout(180)
def test_last_item_resent_after_the_upload_is_acknowledged_again(vehicle):
    """The last item sent again after the upload completed (its ACCEPTED lost) gets ACCEPTED again, as PX4 answers;
    another item then gets ERROR."""
    m, _ = vehicle
    drain(m)
    send_item(m, item_msg(KNOWN[-1], len(KNOWN) - 1, 1, 1))
    ack = recv(m, "MISSION_ACK", 10)
    assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED and ack.target_system == 255
    send_item(m, item_msg(KNOWN[0], 0, 1, 1))
    ack = recv(m, "MISSION_ACK", 10)
    assert ack is not None and ack.type == mav.MAV_MISSION_ERROR
    assert download(m) == [_row(i) for i in KNOWN]


@pytest.mark.timeout(180)
def test_legacy_mission_item_upload(vehicle):
    """An upload answered with legacy MISSION_ITEMs (float x, y) is taken as MISSION_ITEM_INTs are."""
    m, _ = vehicle
    v2 = mm.mavlink
    drain(m)
    m.mav.mission_count_send(1, 1, 1, mav.MAV_MISSION_TYPE_MISSION)
    assert recv(m, "MISSION_REQUEST_INT", 10, lambda r: r.seq == 0) is not None
    row = item_msg(MissionItem("hold_depth", 5.0, 2.0), 0, 1, 1)
    send_item(m, v2.MAVLink_mission_item_message(1, 1, 0, row.frame, row.command, 0, 1, row.param1, row.param2,
                                                 row.param3, row.param4, 0.0, 0.0, row.z, v2.MAV_MISSION_TYPE_MISSION))
    ack = recv(m, "MISSION_ACK", 10)
    assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED
    assert download(m) == [_row(MissionItem("hold_depth", 5.0, 2.0))]


@pytest.mark.timeout(180)
def test_request_for_a_missing_item(vehicle):
    """A MISSION_REQUEST_INT (or MISSION_REQUEST) past the plan's end gets no item but a MISSION_ACK
    INVALID_SEQUENCE to its sender (which ends the download) and a text saying it does not exist; nothing changes."""
    m, _ = vehicle
    drain(m)
    m.mav.mission_request_int_send(1, 1, len(KNOWN))
    ack = recv(m, "MISSION_ACK", 10)
    assert ack is not None and ack.type == mav.MAV_MISSION_INVALID_SEQUENCE
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert text(m, f"mission item {len(KNOWN)} does not exist (0..{len(KNOWN) - 1})") is not None
    m.mav.mission_request_send(1, 1, 7)
    ack = recv(m, "MISSION_ACK", 10)
    assert ack is not None and ack.type == mav.MAV_MISSION_INVALID_SEQUENCE
    assert m.sent_before_a_later_answer("MISSION_ITEM_INT") == []
    assert download(m) == [_row(i) for i in KNOWN]


@pytest.mark.timeout(180)
def test_clear_all_falls_back_to_the_thesis_mission(vehicle):
    """MISSION_CLEAR_ALL is ACCEPTED and the vehicle's plan is the thesis mission from the parameters again."""
    from cagetrack.mission import thesis_mission

    m, _ = vehicle
    drain(m)
    m.mav.mission_clear_all_send(1, 1)
    ack = recv(m, "MISSION_ACK", 10)
    assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED
    assert text(m, "mission cleared") is not None
    assert download(m) == [_row(i) for i in thesis_mission(3.0, 40.0)]


@pytest.mark.timeout(180)
def test_upload_for_another_system_is_ignored(vehicle):
    """A MISSION_COUNT addressed to system 7 starts no upload and changes nothing."""
    m, _ = vehicle
    drain(m)
    m.mav.mission_count_send(7, 1, 1, mav.MAV_MISSION_TYPE_MISSION)
    assert text(m, "addressed to system 7") is not None
    assert m.sent_before_a_later_answer(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"]) == []
    assert download(m) == [_row(i) for i in KNOWN]


@pytest.mark.timeout(180)
def test_other_mission_types_unsupported(vehicle):
    """A geofence or rally upload is refused UNSUPPORTED and the mission stays."""
    m, _ = vehicle
    for kind in (mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY):
        drain(m)
        m.mav.mission_count_send(1, 1, 1, kind)
        ack = recv(m, "MISSION_ACK", 10)
        assert ack is not None and ack.type == mav.MAV_MISSION_UNSUPPORTED
    assert download(m) == [_row(i) for i in KNOWN]


@pytest.mark.timeout(180)
def test_set_current_item_is_reported_or_refused(vehicle):
    """MISSION_SET_CURRENT 1 (not flying the mission) is answered MISSION_CURRENT seq 1 of 3 and no mode change;
    item 7 gets a text saying it does not exist and no MISSION_CURRENT; DO_SET_MISSION_CURRENT 7 is ACKed FAILED
    to its sender, 2 ACCEPTED with MISSION_CURRENT 2."""
    m, _ = vehicle
    drain(m)
    m.mav.mission_set_current_send(1, 1, 1)
    cur = recv(m, "MISSION_CURRENT", 10)
    assert cur is not None and (cur.seq, cur.total) == (1, len(KNOWN))
    drain(m)
    m.mav.mission_set_current_send(1, 1, 7)
    assert text(m, "current mission item refused: mission item 7 does not exist (0..2)") is not None
    assert m.sent_before_a_later_answer("MISSION_CURRENT") == []
    for seq, result in ((7, mav.MAV_RESULT_FAILED), (2, mav.MAV_RESULT_ACCEPTED)):
        drain(m)
        m.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MISSION_CURRENT, 0, seq, 0, 0, 0, 0, 0, 0)
        ack = recv(m, "COMMAND_ACK", 10, lambda a: a.command == mav.MAV_CMD_DO_SET_MISSION_CURRENT)
        assert ack is not None and ack.result == result and ack.target_system == 255
    cur = recv(m, "MISSION_CURRENT", 10)
    assert cur is not None and cur.seq == 2
    hb = recv(m, "HEARTBEAT", 10)
    assert hb is not None and mavutil.mode_string_v10(hb) != "AUTO"  # no switch to the mission, as the spec asks


@pytest.mark.timeout(180)
def test_mission_start_without_sensor_data_is_denied_with_the_reason(vehicle):
    """MISSION_START on a vehicle with no sensor data yet is ACKed DENIED to its sender, the reason in a text."""
    m, _ = vehicle
    drain(m)
    m.mav.command_long_send(1, 1, mav.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = recv(m, "COMMAND_ACK", 10, lambda a: a.command == mav.MAV_CMD_MISSION_START)
    assert ack is not None and ack.result == mav.MAV_RESULT_DENIED and ack.target_system == 255
    assert text(m, "MISSION_START refused: mode mission refused: no sensor data yet") is not None


@pytest.mark.timeout(180)
def test_another_station_cannot_take_over_an_upload(vehicle):
    """While 255/190 uploads, another component of the ground station's system (191) has its MISSION_COUNT and
    item DENIED with a text, as has a stranger (system 254, not SYSID_MYGCS); 255/190's upload completes with its
    own plan."""
    m, _ = vehicle
    new = (MissionItem("hold_depth", 5.0, 2.0), MissionItem("surface"))
    drain(m)
    m.mav.mission_count_send(1, 1, 2, mav.MAV_MISSION_TYPE_MISSION)
    assert recv(m, "MISSION_REQUEST_INT", 10, lambda r: r.seq == 0) is not None
    for sysid, compid in ((255, 191), (254, 190)):
        m.mav.srcSystem, m.mav.srcComponent = sysid, compid
        try:
            m.mav.mission_count_send(1, 1, 1, mav.MAV_MISSION_TYPE_MISSION)
            send_item(m, item_msg(MissionItem("surface"), 0, 1, 1))
        finally:
            m.mav.srcSystem, m.mav.srcComponent = 255, 190
        denied = [recv(m, "MISSION_ACK", 10) for _ in range(2)]
        assert all(a is not None and a.type == mav.MAV_MISSION_DENIED and
                   (a.target_system, a.target_component) == (sysid, compid) for a in denied)
    assert text(m, "a mission upload from system 255 component 190 is in progress") is not None
    assert text(m, "from system 254 component 190 on the ground link: not the ground station") is not None
    for seq in (0, 1):
        send_item(m, item_msg(new[seq], seq, 1, 1))
        nxt = recv(m, ["MISSION_REQUEST_INT", "MISSION_ACK"], 10,
                   lambda x, seq=seq: x.get_type() == "MISSION_ACK" or x.seq != seq)
        assert nxt is not None
    assert nxt.get_type() == "MISSION_ACK" and nxt.type == mav.MAV_MISSION_ACCEPTED and nxt.target_system == 255
    assert download(m) == [_row(i) for i in new]


def test_known_plan_uses_every_kind():
    """The plan the refusals must keep has one item of each kind the vehicle flies."""
    assert {i.kind for i in KNOWN} == set(mm.MISSION_CMDS)
