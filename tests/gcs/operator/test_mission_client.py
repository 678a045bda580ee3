"""The one mission upload client (a state machine fed frames and a clock), the WPL mapping and the cage relay."""

from __future__ import annotations

import math
import time
from collections import deque

import pytest

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError
from cagetrack.mission import MissionItem, item_from_msg, read_wpl, thesis_mission, write_wpl
from gcs.operator.mission_client import MissionUpload, mission_result_name
from gcs.station.relay import CageRelay

mav = mm.mavlink
MISSION = [*thesis_mission(3.0, 40.0), MissionItem("surface", 5.0)]


def _from_vehicle(msg, sysid=1):
    """``msg`` as the ground station receives it from vehicle ``sysid``."""
    tx, rx = mm.new_mav(sysid, mm.VEHICLE_COMPID), mm.new_mav(255, 190)
    (m,) = rx.parse_buffer(msg.pack(tx))
    return m


def _request(seq, sysid=1):
    return _from_vehicle(mav.MAVLink_mission_request_int_message(255, 190, seq, mav.MAV_MISSION_TYPE_MISSION), sysid)


def _ack(result, sysid=1):
    return _from_vehicle(mav.MAVLink_mission_ack_message(255, 190, result, mav.MAV_MISSION_TYPE_MISSION), sysid)


def test_upload_answers_each_request_and_ends_on_ack():
    """MISSION_COUNT first, the item asked for in answer to each request, done and accepted on MISSION_ACK."""
    up = MissionUpload(1, MISSION)
    count = up.start(0.0)
    assert count.get_type() == "MISSION_COUNT" and count.count == 3 and count.target_system == 1
    for seq in range(3):
        item = up.feed(_request(seq), 0.1 * seq)
        assert item.get_type() == "MISSION_ITEM_INT" and item.seq == seq and item.target_system == 1
        assert item_from_msg(item) == MISSION[seq]
        assert up.items_sent == seq + 1 and not up.finished
    assert up.feed(_ack(mav.MAV_MISSION_ACCEPTED), 0.5) is None
    assert up.finished and up.accepted and not up.timed_out


def test_upload_answers_the_deprecated_mission_request_with_an_int_item():
    """A vehicle asking with MISSION_REQUEST (float) still gets MISSION_ITEM_INT."""
    up = MissionUpload(1, MISSION)
    up.start(0.0)
    req = _from_vehicle(mav.MAVLink_mission_request_message(255, 190, 1, mav.MAV_MISSION_TYPE_MISSION))
    assert up.feed(req, 0.1).get_type() == "MISSION_ITEM_INT"


def test_upload_ignores_other_frames_vehicles_and_bad_requests():
    """Telemetry, another vehicle's requests, a request past the end and a fence transfer get no answer."""
    up = MissionUpload(1, MISSION)
    up.start(0.0)
    assert up.feed(_from_vehicle(mm.heartbeat_vehicle(mm.Mode.MISSION)), 0.1) is None
    assert up.feed(_request(0, sysid=2), 0.1) is None
    assert up.feed(_request(3), 0.1) is None
    fence = _from_vehicle(mav.MAVLink_mission_request_int_message(255, 190, 0, mav.MAV_MISSION_TYPE_FENCE))
    assert up.feed(fence, 0.1) is None
    assert up.feed(_ack(mav.MAV_MISSION_ACCEPTED, sysid=2), 0.1) is None and not up.finished


def test_upload_resends_the_last_frame_then_times_out():
    """Unanswered, the last frame is resent every timeout_s, `retries` times; an answer resets the count."""
    up = MissionUpload(1, MISSION, timeout_s=1.5, retries=2)
    count = up.start(0.0)
    assert up.poll(1.4) is None
    assert up.poll(1.5) is count and up.retries_used == 1
    assert up.deadline_s() == pytest.approx(3.0)
    item0 = up.feed(_request(0), 2.0)
    assert up.retries_used == 0
    assert up.poll(3.4) is None and up.poll(3.5) is item0 and up.poll(5.0) is item0 and up.retries_used == 2
    assert up.poll(6.4) is None and not up.finished  # not yet due
    assert up.poll(6.5) is None and up.finished and up.timed_out and not up.accepted
    assert up.feed(_request(1), 6.5) is None  # over: nothing more is sent


def test_upload_refused_says_why():
    """A MISSION_ACK other than accepted ends the upload with the vehicle's result, named."""
    up = MissionUpload(1, MISSION)
    up.start(0.0)
    up.feed(_ack(mav.MAV_MISSION_UNSUPPORTED), 0.2)
    assert up.finished and not up.accepted and up.result == mav.MAV_MISSION_UNSUPPORTED
    assert mission_result_name(up.result) == "MAV_MISSION_UNSUPPORTED" and mission_result_name(250) == "250"


def test_wpl_round_trip_through_mavwp(tmp_path):
    """Mission items written as QGC WPL 110 read back equal, the until-told-otherwise duration included."""
    items = [MissionItem("hold_depth", 40.0, 3.0), MissionItem("track_cage", 110.0), MissionItem("surface")]
    path = tmp_path / "m.waypoints"
    write_wpl(items, path)
    assert path.read_text().splitlines()[0] == "QGC WPL 110"
    assert read_wpl(path) == items
    assert read_wpl(path)[2].duration_s == math.inf


def test_wpl_refuses_an_empty_mission_and_bad_numbers(tmp_path):
    """A file with no items, or a value that is not a number, is refused with the file named."""
    p = tmp_path / "m.waypoints"
    p.write_text("QGC WPL 110\n")
    with pytest.raises(CagetrackError, match="no items") as empty:
        read_wpl(p)
    assert str(p) in str(empty.value)
    p.write_text("QGC WPL 110\n0 1 1 19 forty 0 0 0 0 0 3 1\n")
    with pytest.raises(CagetrackError, match="not a number") as nan:
        read_wpl(p)
    assert str(p) in str(nan.value)


def test_cage_relay_passes_finite_readings_and_refuses_the_rest():
    """A cage reading becomes the vehicle's setpoint; a NaN one is refused with a reason; a frame from anyone but
    the cage sensor is refused and counted, with the sender named."""
    sent, why = [], []
    relay = CageRelay(2, sent.append, why.append)
    cage_tx, rx = mm.new_mav(mm.CAGE_SYSID, mm.CAGE_COMPID), mm.new_mav(255, 190)

    def cage(depth_m):
        (m,) = rx.parse_buffer(mm.mavlink.MAVLink_local_position_ned_message(
            1250, 0.0, 0.0, depth_m, 0.0, 0.0, 0.1).pack(cage_tx))
        return m

    assert relay.feed(cage(3.25))
    assert not relay.feed(cage(math.nan))
    assert not relay.feed(_from_vehicle(mm.heartbeat_vehicle(mm.Mode.MISSION)))
    assert relay.relayed == 1 and relay.refused == 1
    (sp,) = sent
    assert sp.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and sp.target_system == 2
    assert mm.decode_setpoint(sp) == mm.Setpoint(3.25, pytest.approx(0.1), 1.25)
    assert len(why) == 2 and why[0].startswith("cage sensor reading refused: ")
    assert "HEARTBEAT from system 1 component 1 refused: not the cage sensor (100/1)" in why[1]
    assert relay.foreign == {"HEARTBEAT": 1}


class _ScriptedVehicle:
    """A FleetLink stand-in for vehicle_ops: the vehicle's side of an upload, telemetry flowing between answers."""

    def __init__(self, n_items: int, ignore_counts: int = 0, answer: bool = True, reason: str = "") -> None:
        self.n, self.ignore, self.answer, self.reason = n_items, ignore_counts, answer, reason
        self.sent: list = []
        self.queue: deque = deque()

    def send(self, msg, sysid):
        self.sent.append(msg)
        kind = msg.get_type()
        if not self.answer or (kind == "MISSION_COUNT" and self.ignore > 0):
            self.ignore -= kind == "MISSION_COUNT"
            return
        nxt = 0 if kind == "MISSION_COUNT" else msg.seq + 1
        if nxt < self.n:
            self.queue.append(_request(nxt))
            return
        if self.reason:
            self.queue.extend(_from_vehicle(m) for m in mm.statustext_msgs(self.reason, "warning", 3))
        self.queue.append(_ack(mav.MAV_MISSION_INVALID_SEQUENCE if self.reason else mav.MAV_MISSION_ACCEPTED))

    def recv(self, timeout_s):
        if self.queue:
            return self.queue.popleft()
        time.sleep(min(timeout_s, 0.005))
        return _from_vehicle(mm.heartbeat_vehicle(mm.Mode.MISSION))  # telemetry never stops


@pytest.fixture()
def fast(monkeypatch):
    """vehicle_ops with a 50 ms mission time-out."""
    from gcs.operator import vehicle_ops

    monkeypatch.setattr(vehicle_ops, "TIMEOUT_S", 0.05)
    return vehicle_ops


def test_blocking_upload_resends_through_telemetry_and_completes(fast):
    """vehicle_ops.mission_upload resends an unanswered MISSION_COUNT although telemetry keeps arriving, then ends."""
    link = _ScriptedVehicle(3, ignore_counts=2)
    done = []
    fast.mission_upload(link, 1, MISSION, lambda i, n: done.append((i, n)))
    kinds = [m.get_type() for m in link.sent]
    assert kinds == ["MISSION_COUNT"] * 3 + ["MISSION_ITEM_INT"] * 3
    assert done == [(1, 3), (2, 3), (3, 3)]


def test_blocking_upload_times_out_and_says_so(fast):
    """A vehicle that never answers: MISSION_COUNT sent 1 + RETRIES times, then the time-out error."""
    link = _ScriptedVehicle(3, answer=False)
    with pytest.raises(CagetrackError, match=f"timed out after {fast.RETRIES} retries"):
        fast.mission_upload(link, 1, MISSION)
    assert [m.get_type() for m in link.sent] == ["MISSION_COUNT"] * (1 + fast.RETRIES)


def test_blocking_upload_refusal_carries_the_whole_chunked_reason(fast):
    """A refusal names the MAV_MISSION_RESULT and the vehicle's reason, joined from its STATUSTEXT chunks."""
    reason = "mission item 2 refused: surface after track_cage needs a duration, the mission would never end"
    link = _ScriptedVehicle(3, reason=reason)
    with pytest.raises(CagetrackError) as err:
        fast.mission_upload(link, 1, MISSION)
    assert "refused the mission: MAV_MISSION_INVALID_SEQUENCE" in str(err.value) and reason in str(err.value)
