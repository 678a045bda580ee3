"""Who may send what, over real processes: a stranger (system 200) on its own socket or Zenoh session.

Judged by the truth: in lockstep the sim bridge's trace with a stranger sending throughout must equal the
in-process run (any command, parameter, mission or setpoint of the stranger's taken would move it), and the
vehicle's own answers (its plan downloaded, its parameters read by the real ground station) must be unchanged.
"""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack import messages as mm
from cagetrack.app.simulate import run_scenario
from cagetrack.link import Inbox, LinkSpec, key, open_link
from cagetrack.mission import MissionItem, item_msg
from cagetrack.modes import Mode
from gcs.station.demo import handoff_from_events, read_trace
from gcs.station.launch import free_port, start_system, stop_processes, transport_string
from tests.conftest import wait_until

mav = mm.mav
STRANGER = (200, 1)


def _assert_equals_reference(trace_path, name: str = "sea-trial") -> None:
    ref = run_scenario(name)
    tr = read_trace(trace_path)
    np.testing.assert_array_equal(tr["t_s"], ref.t_s)
    assert np.max(np.abs(tr["depth_m"] - ref.depth_m)) < 1e-6
    assert np.max(np.abs(tr["planes_rad"] - ref.planes_rad)) < 1e-5


def _hostile_round(t_ms: int) -> list:
    """Everything a stranger might ask of the vehicle, once (``t_ms``: the vehicle's time as the stranger sees it)."""
    enabled = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    return [
        mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, enabled, int(Mode.SURFACE), 0, 0, 0, 0, 0),
        mav.MAVLink_command_int_message(1, 1, 0, mav.MAV_CMD_DO_SET_MODE, 0, 0, enabled, int(Mode.MANUAL),
                                        0, 0, 0, 0, 0),
        mav.MAVLink_set_mode_message(1, enabled, int(Mode.DEPTH_HOLD)),
        mav.MAVLink_param_set_message(1, 1, b"DEPTH_MAX_M", 200.0, mav.MAV_PARAM_TYPE_REAL32),
        mav.MAVLink_param_set_message(1, 1, b"MIS_DEPTH_M", 15.0, mav.MAV_PARAM_TYPE_REAL32),
        mav.MAVLink_mission_count_message(1, 1, 1, mav.MAV_MISSION_TYPE_MISSION),
        item_msg(MissionItem("hold_depth", 60.0, 15.0), 0, 1, 1),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0),
        mm.setpoint_msg(1, 8.0, 0.0, t_ms / 1e3),
        mm.setpoint_msg(1, 8.0, 0.0, (t_ms + 125) / 1e3),
    ]


class ZenohStranger:
    """A Zenoh client of the ground station's peer: system 200 publishing on the vehicle's ``gcs2veh``, reading
    ``veh2gcs``; and, on the same session, frames forged with the ground station's own ids (255/190)."""

    def __init__(self, transport: str) -> None:
        endpoints = (transport.partition(":")[2],)
        self.inbox = Inbox()
        self.link = open_link("stranger", LinkSpec("zenoh", endpoints=endpoints, pub_key=key(1, "gcs2veh"),
                                                   sub_key=key(1, "veh2gcs")), self.inbox, *STRANGER)
        self.forged = open_link("forged", LinkSpec("zenoh", endpoints=endpoints, pub_key=key(1, "gcs2veh"),
                                                   sub_key=key(1, "unused")), Inbox(), mm.GCS_SYSID, mm.GCS_COMPID)
        self.received: list = []
        self.rounds = 0
        self.t_ms = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            while (r := self.inbox.get(0.0)) is not None:
                self.received.append(r.msg)
                if r.msg.get_type() == "ATTITUDE":
                    self.t_ms = int(r.msg.time_boot_ms)
            self.link.send_all(_hostile_round(self.t_ms))
            # the ground station's ids, the stamp from the far future: one frame must not hold the cage target
            self.forged.send_all([mm.setpoint_msg(1, 8.0, 0.0, (2**32 - 1) / 1e3),
                                  mm.setpoint_msg(1, 8.0, 0.0, (self.t_ms + 3_600_000) / 1e3)])
            self.rounds += 1
            time.sleep(0.05)

    def answers(self, kind: str) -> list:
        """The vehicle's frames of ``kind`` addressed to the stranger."""
        return [m for m in self.received if m.get_type() == kind and m.get_srcSystem() == 1
                and (m.target_system, m.target_component) == STRANGER]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.forged.close()
        self.link.close()


@pytest.mark.timeout(300)
def test_a_stranger_throughout_a_lockstep_mission_changes_nothing(tmp_path, systems):
    """Over Zenoh, system 200 sends mode commands, PARAM_SETs (DEPTH_MAX_M 200, MIS_DEPTH_M 15), a mission and
    MISSION_START, its own setpoints, and forged far-future setpoints every 50 ms through the whole sea trial, and
    injects items into the real ground station's upload: the trace equals the in-process run to 1e-6 m, the hand-off
    is at 40 s, the ground station's upload is accepted, the parameters read back unchanged, and the stranger got
    DENIED for its commands and missions and PERMISSION_DENIED for its parameters."""
    transport = transport_string("zenoh")
    system = start_system(transport, tmp_path, "sea-trial")
    systems.append(system)
    stranger = ZenohStranger(transport)
    try:
        system.send("upload sea-trial")
        assert system.wait_sim(240.0) == 0
        up = system.wait_event(lambda e: e["event"] == "mission_upload", 30.0, "the ground station's upload")
        assert up["result"] == "accepted" and up["items"] == 3
        for name in ("DEPTH_MAX_M", "MIS_DEPTH_M"):
            system.send(f"param-get {name}")
        params = {n: system.wait_event(lambda e, n=n: e["event"] == "param" and e["name"] == n, 30.0, n)["value"]
                  for n in ("DEPTH_MAX_M", "MIS_DEPTH_M")}
        assert params == {"DEPTH_MAX_M": 20.0, "MIS_DEPTH_M": 3.0}
    finally:
        stranger.close()
        system.close()
    assert stranger.rounds > 20  # it did talk throughout
    _assert_equals_reference(system.trace_path)
    assert handoff_from_events(system.events()) == 40.0
    acks = {(a.command, a.result) for a in stranger.answers("COMMAND_ACK")}
    assert acks == {(mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_DENIED),
                    (mav.MAV_CMD_MISSION_START, mav.MAV_RESULT_DENIED)}
    assert {a.type for a in stranger.answers("MISSION_ACK")} == {mav.MAV_MISSION_DENIED}
    assert {e.error for e in stranger.answers("PARAM_ERROR")} == {mav.MAV_PARAM_ERROR_PERMISSION_DENIED}
    # (it sniffs the vehicle's stream: the two values the ground station read, no answer to its own ~200 requests)
    values = [(mm.param_id(m), m.param_value) for m in stranger.received if m.get_type() == "PARAM_VALUE"]
    assert sorted(values) == [("DEPTH_MAX_M", 20.0), ("MIS_DEPTH_M", 3.0)]
    log = system.log_path("agent").read_text()
    refusals = re.findall(r"refused COMMAND_LONG from system 200 component 1 on the ground link", log)
    assert 0 < len(refusals) <= stranger.rounds // 4  # said 1/s (after a burst), never once per frame
    assert "cage setpoint stamped" in log and "before the vehicle's time began" in log


@pytest.mark.timeout(300)
def test_a_stranger_flooding_the_hil_port_from_before_the_start_never_takes_the_sensor_link(tmp_path, systems):
    """UDP, lockstep: system 200 (and component 99 of the vehicle's system) send heartbeats and sensor steps to the
    vehicle's HIL port from before the agent starts: the sim bridge still becomes the link's peer, the planes go to
    it, and the trace equals the in-process run."""
    transport = transport_string("udp")
    hil_port = int(transport.rsplit(":", 1)[1]) + 10
    stop = threading.Event()
    sent = [0]

    def flood() -> None:
        a, b = mm.new_mav(200, mm.SIM_COMPID), mm.new_mav(1, 99)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.is_set():
                for enc in (a, b):
                    frames = [mm.heartbeat_other(mav.MAV_TYPE_GENERIC), *mm.hil_sensor_msgs(0.0, 9.0, 0.3, 0.0, 0.0)]
                    for f in frames:
                        try:
                            s.sendto(bytes(f.pack(enc)), ("127.0.0.1", hil_port))
                        except OSError:
                            pass  # not bound yet
                sent[0] += 1
                time.sleep(0.002)

    thread = threading.Thread(target=flood, daemon=True)
    thread.start()
    try:
        time.sleep(0.3)
        system = start_system(transport, tmp_path, "sea-trial")
        systems.append(system)
        assert system.wait_sim(240.0) == 0
    finally:
        stop.set()
        thread.join(5.0)
    system.close()
    assert sent[0] > 100
    _assert_equals_reference(system.trace_path)
    log = system.log_path("agent").read_text()
    assert "refused HIL_SENSOR from system 200 component 220 on the hil link" in log
    assert "refused HEARTBEAT from system 1 component 99 on the hil link" in log


# --- missions over a real agent process, the test as its ground station and a stranger on its own socket ---

KNOWN = (MissionItem("hold_depth", 12.0, 4.0), MissionItem("track_cage", 30.0), MissionItem("surface"))
NEW = (MissionItem("hold_depth", 5.0, 2.0), MissionItem("surface"))


def _row(item: MissionItem) -> tuple:
    m = item_msg(item, 0)
    return (m.command, m.param1, m.param2, m.z)


def _recv(conn, types, timeout_s: float = 10.0, cond=lambda m: True):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    return None


def _upload(gcs, items) -> int:
    gcs.mav.mission_count_send(1, 1, len(items), mav.MAV_MISSION_TYPE_MISSION)
    while True:
        m = _recv(gcs, ["MISSION_REQUEST_INT", "MISSION_ACK"], 10, lambda x: x.target_system == 255)
        assert m is not None, "no answer to the upload"
        if m.get_type() == "MISSION_ACK":
            return m.type
        gcs.mav.send(item_msg(items[m.seq], m.seq, 1, 1))


def _download(gcs) -> list[tuple]:
    gcs.mav.mission_request_list_send(1, 1)
    count = _recv(gcs, "MISSION_COUNT", 10, lambda x: x.target_system == 255)
    assert count is not None
    rows = []
    for seq in range(count.count):
        gcs.mav.mission_request_int_send(1, 1, seq)
        it = _recv(gcs, "MISSION_ITEM_INT", 10, lambda x, seq=seq: x.seq == seq)
        assert it is not None
        rows.append((it.command, it.param1, it.param2, it.z))
    return rows


@pytest.fixture
def agent_and_stranger(tmp_path):
    """A vehicle agent alone; mavutil as its ground station (255/190); a stranger (200/1) sending to the agent's
    own ground socket (its address as the ground station sees it). The vehicle answers on its ground link, so the
    answers to the stranger reach the ground station's socket, addressed to 200/1."""
    port, base = free_port(), free_port(11)
    log = open(tmp_path / "agent.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "agent", "--link", f"udp:127.0.0.1:{base}",
                             "--ground", f"udpout:127.0.0.1:{port}", "--startup-timeout", "900"],
                            stdout=log, stderr=log, stdin=subprocess.DEVNULL, text=True)
    log.close()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    stranger = None
    try:
        assert gcs.wait_heartbeat(timeout=60) is not None, (tmp_path / "agent.log").read_text()
        host, agent_port = wait_until(lambda: next(iter(gcs.clients), None), 10, "the agent's address")
        stranger = mavutil.mavlink_connection(f"udpout:{host}:{agent_port}", source_system=STRANGER[0],
                                              source_component=STRANGER[1])
        yield gcs, stranger, proc
    finally:
        for c in (gcs, stranger):
            if c is not None:
                c.close()
        stop_processes([proc])


@pytest.mark.timeout(120)
def test_items_injected_into_the_ground_stations_upload_are_refused_and_the_old_plan_is_kept(agent_and_stranger):
    """During the ground station's upload: the stranger's MISSION_COUNT and item (hold 15 m) are DENIED to it and
    FENCE items under the station's own ids are UNSUPPORTED; until the upload completes a download gives the old
    plan, after it exactly the station's new plan; the stranger's own upload and a FENCE clear change nothing."""
    gcs, stranger, proc = agent_and_stranger
    assert _upload(gcs, KNOWN) == mav.MAV_MISSION_ACCEPTED
    gcs.mav.mission_count_send(1, 1, len(NEW), mav.MAV_MISSION_TYPE_MISSION)
    assert _recv(gcs, "MISSION_REQUEST_INT", 10, lambda r: r.seq == 0 and r.target_system == 255) is not None
    stranger.mav.mission_count_send(1, 1, 1, mav.MAV_MISSION_TYPE_MISSION)
    stranger.mav.send(item_msg(MissionItem("hold_depth", 60.0, 15.0), 0, 1, 1))
    denied = [_recv(gcs, "MISSION_ACK", 10, lambda a: a.target_system == 200) for _ in range(2)]
    assert all(a is not None and a.type == mav.MAV_MISSION_DENIED and a.target_component == 1 for a in denied)
    fence = item_msg(MissionItem("hold_depth", 60.0, 15.0), 0, 1, 1)
    fence.mission_type = mav.MAV_MISSION_TYPE_FENCE
    gcs.mav.send(fence)
    nack = _recv(gcs, "MISSION_ACK", 10, lambda a: a.target_system == 255)
    assert nack is not None and (nack.type, nack.mission_type) == (mav.MAV_MISSION_UNSUPPORTED,
                                                                    mav.MAV_MISSION_TYPE_FENCE)
    for seq, it in enumerate(NEW):
        gcs.mav.send(item_msg(it, seq, 1, 1))
        nxt = _recv(gcs, ["MISSION_REQUEST_INT", "MISSION_ACK"], 10,
                    lambda x, seq=seq: x.target_system == 255 and (x.get_type() == "MISSION_ACK" or x.seq != seq))
        assert nxt is not None
        if seq == 0:
            assert _download(gcs) == [_row(i) for i in KNOWN]  # the old plan until the whole new one is in
    assert nxt.get_type() == "MISSION_ACK" and nxt.type == mav.MAV_MISSION_ACCEPTED
    assert _download(gcs) == [_row(i) for i in NEW]
    stranger.mav.mission_clear_all_send(1, 1)
    gcs.mav.mission_clear_all_send(1, 1, mav.MAV_MISSION_TYPE_FENCE)
    assert _recv(gcs, "MISSION_ACK", 10, lambda a: a.target_system == 200 and a.type == mav.MAV_MISSION_DENIED)
    assert _recv(gcs, "MISSION_ACK", 10, lambda a: a.target_system == 255 and a.type == mav.MAV_MISSION_UNSUPPORTED)
    assert _download(gcs) == [_row(i) for i in NEW]
    assert proc.poll() is None
