"""Real time: three processes on the wall clock; telemetry at 8 Hz; a mode change takes effect."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack.modes import Mode
from gcs.station.demo import read_trace
from gcs.station.launch import start_system, transport_string


def _tlog(path):
    """(wall time, message) of every frame in a .tlog, read by pymavlink."""
    m = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while (msg := m.recv_match()) is not None:
        out.append((msg._timestamp, msg))
    return out


@pytest.mark.timeout(120)
@pytest.mark.parametrize("kind", ["udp", "zenoh"])
def test_realtime_telemetry_and_mode_change(kind, tmp_path, systems):
    """Over >= 20 s of wall clock telemetry comes at ~8 Hz and GUIDED from the gcs is acked and flown."""
    system = start_system(transport_string(kind), tmp_path, "sea-trial", realtime=True)
    systems.append(system)
    assert system.wait_event(lambda e: e["event"] == "mode" and e["mode"] == "mission", 20.0)
    time.sleep(8.0)
    sent_wall = time.time()
    system.send("mode cage_tracking")
    ack = system.wait_event(lambda e: e["event"] == "ack" and e["wall"] >= sent_wall, 5.0)
    assert ack is not None and ack["accepted"] and ack["command"] == 176
    mode = system.wait_event(lambda e: e["event"] == "mode" and e["mode"] == "cage_tracking", 3.0)
    assert mode is not None and mode["ardusub"] == "GUIDED"
    while time.time() - sent_wall < 14.0:
        time.sleep(0.2)
    assert all(system.alive(n) for n in ("sim", "agent", "gcs"))
    system.close()

    frames = _tlog(system.tlog_path)
    att = [(w, m) for w, m in frames if m.get_type() == "ATTITUDE"]
    span = att[-1][0] - att[0][0]
    assert span >= 20.0
    rate_hz = (len(att) - 1) / span
    assert 7.0 < rate_hz < 9.0
    # The vehicle's own clock: one ATTITUDE per 125 ms step.
    steps = np.diff([m.time_boot_ms for _, m in att])
    assert np.median(steps) == 125
    # Taking effect: compensator states (error-space) appear only after the change, and the
    # reported target follows the heaving cage instead of the fixed 3 m hold depth.
    xcom_before = [m for w, m in frames if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "XCOM1"
                   and w < sent_wall]
    xcom_after = [m for w, m in frames if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "XCOM1"
                  and w > ack["wall"]]
    assert not xcom_before and len(xcom_after) > 40
    settled = ack["wall"] + 0.5
    targets = [m.z for w, m in frames if m.get_type() == "POSITION_TARGET_LOCAL_NED" and w > settled]
    assert np.ptp(targets) > 0.3
    hb = [m for w, m in frames if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and w > settled]
    assert hb and all(m.custom_mode == Mode.CAGE_TRACKING for m in hb)
    assert all(mavutil.mode_string_v10(m) == "GUIDED" for m in hb)
    kinds = {m.get_type() for _, m in frames if m.get_srcSystem() == 1}
    assert {"LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW", "SCALED_PRESSURE", "VFR_HUD", "NAMED_VALUE_FLOAT",
            "POSITION_TARGET_LOCAL_NED", "STATUSTEXT", "COMMAND_ACK", "MISSION_CURRENT"} <= kinds
    hud = [m for _, m in frames if m.get_type() == "VFR_HUD"]
    pos = [m for _, m in frames if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1]
    assert hud[-1].alt == pytest.approx(-pos[-1].z, abs=0.05)
    tr = read_trace(system.trace_path)
    assert tr["t_s"].size >= 160
    assert tr["late"].mean() < 0.1  # start-up steps before the links are up count as late
