"""Bad input over real sockets: refused with a reason, the processes live on, nothing is lost."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack import messages as mm
from cagetrack.app.simulate import run_scenario
from gcs.station.demo import read_trace
from gcs.station.launch import start_system, transport_string
from tests.conftest import wait_until
from tests.protocol.conftest import recv as _recv


def _texts(m, needle, timeout_s=60.0):
    """The first text containing ``needle``, its STATUSTEXT chunks joined (mm.StatusTextAssembler); None if none
    within ``timeout_s`` (a guard against a hang, generous for a loaded machine)."""
    asm = mm.StatusTextAssembler()
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = _recv(m, "STATUSTEXT", min(1.0, max(0.0, end - time.monotonic())))
        hit = next((t for t in (asm.add(msg) if msg is not None else []) if needle in t.text), None)
        if hit is not None:
            return hit
    return None


@pytest.fixture
def vehicle(mavutil_ground):
    """Agent + sim bridge in real time, a mavutil ground station on the agent's ground link, in AUTO."""
    m, system = mavutil_ground
    assert m.wait_heartbeat(timeout=20) is not None
    assert _recv(m, "HEARTBEAT", 20, lambda h: mavutil.mode_string_v10(h) == "AUTO")
    return m, system


def _alive_and_flying(m, system):
    """Telemetry still flows and a parameter read is still answered."""
    assert system.alive("agent") and system.alive("sim")
    assert _recv(m, "ATTITUDE", 15) is not None  # (guards against a hang, generous for a loaded machine)
    m.mav.param_request_read_send(1, 1, b"ES_GATE_M", -1)
    assert _recv(m, "PARAM_VALUE", 15, lambda p: p.param_id == "ES_GATE_M") is not None


@pytest.mark.timeout(120)
def test_malformed_truncated_and_unknown_frames(vehicle):
    """Garbage, a bad CRC, a truncated frame and an unknown message id are each reported."""
    m, system = vehicle
    good = mm.mavlink.MAVLink_param_request_read_message(1, 1, b"ES_GATE_M", -1).pack(mm.new_mav(255, 190))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = b"\x39\x30\x00"  # message id 12345: no such message in common
    for raw in (b"\x00\x01\x02garbage", bytes(bad_crc), good[:9], bytes(unknown)):
        m.write(raw)
    assert _texts(m, "dropped bad frame") is not None
    _alive_and_flying(m, system)
    log = system.log_path("agent").read_text()
    assert "dropped bad frame" in log and "truncated" in log


@pytest.mark.timeout(120)
def test_wrong_target_system_is_refused(vehicle):
    """A mode command for system 7 is refused with the reason and changes nothing."""
    m, system = vehicle
    m.mav.command_long_send(7, 1, mm.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 19, 0, 0, 0, 0, 0)
    st = _texts(m, "addressed to system 7")
    assert st is not None
    hb = _recv(m, "HEARTBEAT", 3, lambda h: h.get_srcSystem() == 1)
    assert mavutil.mode_string_v10(hb) == "AUTO"
    _alive_and_flying(m, system)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("depth_m, reason", [(math.nan, "not finite"), (-1.0, "outside the depth limits"),
                                             (25.0, "outside the depth limits")])
def test_bad_setpoints_are_refused(vehicle, depth_m, reason):
    """NaN, above-surface and below-DEPTH_MAX_M setpoints are refused; a good one sent after is taken."""
    m, system = vehicle
    m.mav.send(mm.setpoint_msg(1, depth_m, 0.0, 1000.0))
    st = _texts(m, "refused SET_POSITION_TARGET_LOCAL_NED")  # the whole text, however many chunks
    assert st is not None
    assert reason in st.text, st.text
    assert reason in system.log_path("agent").read_text()
    _alive_and_flying(m, system)
    # a good setpoint after the bad one is taken: cage tracking, refused without any setpoint (see
    # test_mode_whose_precondition_fails_is_denied_with_the_reason), is now accepted and the vehicle
    # reports the good depth as its target
    good_m = 3.7
    now = _recv(m, "ATTITUDE", 3)
    m.mav.send(mm.setpoint_msg(1, good_m, 0.0, now.time_boot_ms / 1e3))
    m.set_mode("GUIDED")
    ack = _recv(m, "COMMAND_ACK", 5, lambda a: a.command == mm.mavlink.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result == mm.mavlink.MAV_RESULT_ACCEPTED
    hb = _recv(m, "HEARTBEAT", 3, lambda h: h.get_srcSystem() == 1 and mavutil.mode_string_v10(h) == "GUIDED")
    assert hb is not None
    target = _recv(m, "POSITION_TARGET_LOCAL_NED", 3)
    assert target is not None and target.z == pytest.approx(good_m, abs=1e-6)


@pytest.mark.timeout(120)
def test_unknown_mode_is_denied(vehicle):
    """Mode 42 by COMMAND_LONG and by SET_MODE is denied with the known modes listed."""
    m, system = vehicle
    cmd = mm.mavlink.MAV_CMD_DO_SET_MODE
    for send in (lambda: m.mav.command_long_send(1, 1, cmd, 0, 1, 42, 0, 0, 0, 0, 0),
                 lambda: m.mav.set_mode_send(1, 1, 42)):
        send()
        seen = {}
        end = time.monotonic() + 30  # a guard: the loop ends once both are seen
        while len(seen) < 2 and time.monotonic() < end:
            msg = _recv(m, ["COMMAND_ACK", "STATUSTEXT"], 1.0,
                        lambda x: x.get_type() == "COMMAND_ACK" or "no such mode 42" in x.text)
            if msg is not None:
                seen.setdefault(msg.get_type(), msg)
        assert seen["COMMAND_ACK"].result == mm.mavlink.MAV_RESULT_DENIED
        assert "STATUSTEXT" in seen
    hb = _recv(m, "HEARTBEAT", 3, lambda h: h.get_srcSystem() == 1)
    assert mavutil.mode_string_v10(hb) == "AUTO"
    _alive_and_flying(m, system)


@pytest.mark.timeout(240)
def test_garbage_on_every_port_loses_nothing_in_lockstep(tmp_path, systems):
    """Garbage datagrams into every bound port mid-run leave the lockstep trace equal to in process."""
    conn = transport_string("udp")
    base = int(conn.rsplit(":", 1)[1])
    system = start_system(conn, tmp_path, "sea-trial")
    systems.append(system)
    wait_until(lambda: any(e["event"] == "mode" and e["mode"] == "mission" for e in system.events()), 120.0,
               "the vehicle in MISSION")
    garbage = [b"\xfd\x09\x00garbage", b"\xfe\x05" + bytes(20), b"\x00" * 300,
               mm.mavlink.MAVLink_heartbeat_message(1, 2, 3, 4, 5, 3).pack(mm.new_mav(1, 1))[:-3]]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(40):
            for port in (base, base + 1, base + 10):
                for g in garbage:
                    s.sendto(g, ("127.0.0.1", port))
            time.sleep(0.05)
    assert system.wait_sim(180.0) == 0
    codes = system.close()
    assert codes == {"gcs": 0, "agent": 0, "sim": 0}
    tr = read_trace(system.trace_path)
    ref = run_scenario("sea-trial")
    assert np.max(np.abs(tr["depth_m"] - ref.depth_m)) < 1e-6
    # Every bound port is connected to its live peer by then: the kernel turns the garbage away before any
    # process sees it (cagetrack.link, udpin), so no process counts or reports it.
    for name in ("agent", "gcs"):
        assert "dropped bad frame" not in system.log_path(name).read_text()


@pytest.mark.timeout(120)
def test_mode_whose_precondition_fails_is_denied_with_the_reason(vehicle):
    """GUIDED (cage tracking) without any cage setpoint is denied, saying none was received."""
    m, system = vehicle
    m.set_mode("GUIDED")
    seen = {}
    end = time.monotonic() + 30  # a guard: the loop ends once both are seen
    while len(seen) < 2 and time.monotonic() < end:
        msg = _recv(m, ["COMMAND_ACK", "STATUSTEXT"], 1.0,
                    lambda x: x.get_type() == "COMMAND_ACK" or "refused" in x.text)
        if msg is not None:
            seen.setdefault(msg.get_type(), msg)
    assert seen["COMMAND_ACK"].result == mm.mavlink.MAV_RESULT_DENIED
    assert "mode cage_tracking refused" in seen["STATUSTEXT"].text
    assert "no cage-depth setpoint" in system.log_path("agent").read_text()
    hb = _recv(m, "HEARTBEAT", 3, lambda h: h.get_srcSystem() == 1)
    assert mavutil.mode_string_v10(hb) == "AUTO"
    _alive_and_flying(m, system)


@pytest.mark.timeout(240)
def test_scheduled_depth_refused_in_flight_is_said_once_and_the_run_goes_on(tmp_path, systems):
    """DEPTH_MAX_M lowered to 8 m mid-run: the schedule's 10 m is refused once with the reason, the run completes."""
    path = tmp_path / "steps.toml"
    path.write_text('[scenario]\nname = "steps"\nduration_s = 600.0\n[vehicle]\ninitial_depth_m = 4.0\n'
                    '[control]\nmode = "depth_hold"\ndepth_schedule = [[0, 4.0], [10, 10.0]]\n'
                    'depth_schedule_repeat_s = 20.0\n')
    system = start_system(transport_string("udp"), tmp_path, str(path))
    systems.append(system)
    wait_until(lambda: any(e["event"] == "mode" for e in system.events()), 120.0, "the vehicle's first mode")
    system.send("param-set DEPTH_MAX_M 8")
    assert system.wait_sim(180.0) == 0
    assert system.alive("agent") and system.alive("gcs")
    wait_until(lambda: any("hold depth refused" in e.get("text", "") for e in system.events()), 60.0,
               "the agent's 'hold depth refused' in the gcs's events")
    codes = system.close()
    assert codes == {"gcs": 0, "agent": 0, "sim": 0}
    said = [e for e in system.events() if e["event"] == "statustext" and "hold depth refused" in e.get("text", "")]
    assert len(said) == 1, said
    assert "10 m outside the depth limits [0, 8] m" in said[0]["text"]
    tr = read_trace(system.trace_path)
    assert tr["t_s"].size == 4800
    late = tr["t_s"] > said[0]["t_s"] + 30.0
    assert late.sum() > 100 and tr["depth_m"][late].max() < 6.0  # kept at 4 m from then on
