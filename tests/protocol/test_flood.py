"""Bad frames cost almost nothing: counted and reported in SYS_STATUS, said once a second per kind, and a
flood on the ground port never costs a sensor step (real agent processes, real sockets)."""

from __future__ import annotations

import random
import socket
import threading
import time

import pytest

from cagetrack import messages as mm
from cagetrack.link import Inbox, open_link, parse
from gcs.station.launch import free_port, start_system, transport_string
from tests.protocol.conftest import recv as _recv

mav = mm.mav


def _frames():
    """One of each kind: no start byte, bad CRC, truncated, unknown id, and a command for another system."""
    enc = mm.new_mav(255, 190)
    good = bytes(mav.MAVLink_param_request_read_message(1, 1, b"ES_GATE_M", -1).pack(enc))
    crc = bytearray(good)
    crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = b"\x39\x30\x00"  # message id 12345: not in common
    other = bytes(mav.MAVLink_command_long_message(7, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 19, 0, 0, 0, 0, 0
                                                   ).pack(enc))
    return {"garbage": b"\x00\x01\x02garbage", "bad_crc": bytes(crc), "truncated": good[:9],
            "unknown_id": bytes(unknown), "wrong_target": other}


@pytest.mark.timeout(120)
def test_sys_status_carries_the_counts_of_each_kind(mavutil_ground):
    """50 bad-CRC, 30 no-start-byte, 20 truncated, 10 unknown-id and 5 wrong-target frames: SYS_STATUS on the
    ground link counts each kind exactly, and their sum in errors_comm."""
    m, system = mavutil_ground
    assert m.wait_heartbeat(timeout=30) is not None
    f = _frames()
    plan = {"bad_crc": 50, "garbage": 30, "truncated": 20, "unknown_id": 10, "wrong_target": 5}
    for kind, n in plan.items():
        for _ in range(n):
            m.write(f[kind])
            time.sleep(0.001)  # well below what the socket buffer holds: none lost by the kernel
    want = (50, 30 + 20, 10, 5)
    st = _recv(m, "SYS_STATUS", 30, lambda s: (s.errors_count1, s.errors_count2, s.errors_count3,
                                               s.errors_count4) == want)
    assert st is not None, "no SYS_STATUS with the counts sent"
    assert st.errors_comm == sum(want)
    assert system.alive("agent") and system.alive("sim")


@pytest.mark.timeout(120)
def test_a_flood_of_one_refusal_is_said_once_a_second_with_the_count(mavutil_ground):
    """2000 commands for system 7 in a burst: at most one STATUSTEXT per second of it, and a later one says how
    many were suppressed; the agent's log has as few lines of it."""
    m, system = mavutil_ground
    assert m.wait_heartbeat(timeout=30) is not None
    other = _frames()["wrong_target"]
    t0 = time.monotonic()
    for i in range(2000):
        m.write(other)
        if i % 100 == 0:
            time.sleep(0.005)
    burst_s = time.monotonic() - t0
    texts, end = [], time.monotonic() + 5.0
    while time.monotonic() < end:
        msg = _recv(m, "STATUSTEXT", 0.5)
        if msg is not None and ("addressed to system 7" in msg.text or "wrong_target" in msg.text):
            texts.append(msg.text)
    assert texts, "the refusal was never said"
    # a burst of a few (AgentNode.TEXT_BURST), then one a second while it lasts and for the 5 s listened: not 2000
    assert len(texts) <= 5 + 1 + burst_s + 5.0
    assert any("more since" in t for t in texts), texts
    lines = [ln for ln in system.log_path("agent").read_text().splitlines() if "addressed to system 7" in ln
             or "wrong_target" in ln]
    assert 1 <= len(lines) <= 5 + 1 + burst_s + 5.0


def _fake_sim(hil_port: int, steps: int, stop: threading.Event) -> dict[int, float]:
    """Send sensor steps 0 .. steps-1 to the agent, each until its HIL_ACTUATOR_CONTROLS comes back; the replies."""
    inbox = Inbox(("hil",))
    link = open_link("hil", parse(f"udpout:127.0.0.1:{hil_port}"), inbox, mm.VEHICLE_SYSID, mm.SIM_COMPID)
    replies: dict[int, float] = {}
    try:
        for k in range(steps):
            t_s = k * 0.125
            t_us = mm.us(t_s)
            sent = -1.0
            end = time.monotonic() + 60.0  # a guard against a hang, never a verdict on speed
            while t_us not in replies and time.monotonic() < end and not stop.is_set():
                if time.monotonic() - sent > 0.5:  # the agent may not be up yet: resend
                    link.send_all(mm.hil_sensor_msgs(t_s, 3.0, 0.0, 0.0, 0.0))
                    sent = time.monotonic()
                r = inbox.get(0.05)
                if r is not None and r.msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                    replies[int(r.msg.time_usec)] = float(r.msg.controls[0])
            if t_us not in replies:
                break
    finally:
        link.close()
    return replies


def _flood(addr: tuple[str, int], stop: threading.Event, sent: list[int]) -> None:
    """Random bytes, malformed frames and hostile valid frames into ``addr`` as fast as one thread can."""
    enc = mm.new_mav(255, 190)
    rng = random.Random(7)
    f = _frames()
    hostile = [bytes(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH", 1.0, mav.MAV_PARAM_TYPE_REAL32).pack(enc)),
               bytes(mav.MAVLink_command_long_message(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc)),
               bytes(mav.MAVLink_mission_count_message(1, 1, 0, 0).pack(enc)), *f.values()]
    n = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        while not stop.is_set():
            for _ in range(64):
                s.sendto(rng.randbytes(rng.randint(1, 120)) if n % 3 == 0 else hostile[n % len(hostile)], addr)
                n += 1
    sent.append(n)


@pytest.mark.timeout(240)
def test_an_agent_flooded_on_its_ground_port_answers_every_sensor_step(tmp_path, systems):
    """A real agent process whose ground port takes garbage and hostile frames at full rate answers each of 300
    sensor steps of a fake sim bridge with the planes for that step; SYS_STATUS shows the flood."""
    conn = transport_string("udp")
    hil_port = int(conn.rsplit(":", 1)[1]) + 10
    gport = free_port()
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", gport))
    ground.settimeout(30.0)
    system = start_system(conn, tmp_path, "sea-trial", realtime=True, sim=False, gcs=False,
                          agent_args=("--ground", f"udpout:127.0.0.1:{gport}"))
    systems.append(system)
    stop, sent = threading.Event(), []
    try:
        _, agent_addr = ground.recvfrom(4096)  # its heartbeat: the agent's own (ephemeral) ground port
        flooder = threading.Thread(target=_flood, args=(agent_addr, stop, sent), daemon=True)
        flooder.start()
        replies = _fake_sim(hil_port, 300, stop)
        stop.set()
        flooder.join(10.0)
        assert sorted(replies) == [mm.us(k * 0.125) for k in range(300)], f"{len(replies)} of 300 steps answered"
        assert all(-1.0 <= c <= 1.0 for c in replies.values())
        assert system.alive("agent")
        enc = mm.new_mav(mm.VEHICLE_SYSID, mm.VEHICLE_COMPID)
        best = 0
        end = time.monotonic() + 10.0
        while time.monotonic() < end and best == 0:
            data, _ = ground.recvfrom(65535)
            for msg in enc.parse_buffer(data) or []:
                if msg.get_type() == "SYS_STATUS":
                    best = max(best, msg.errors_comm)
        assert best > 0, "SYS_STATUS never counted the flood"
        assert sent and sent[0] > 1000
    finally:
        stop.set()
        ground.close()
