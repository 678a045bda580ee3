"""Real time: three processes on the wall clock; telemetry every 125 ms of vehicle time; a mode change takes effect.

Verdicts are on the vehicle's own time stamps and on the order of events, never on the wall clock
(the machine running the tests may be loaded).
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack.modes import Mode
from gcs.station.demo import read_trace
from gcs.station.launch import start_system, transport_string
from tests.conftest import TlogTail, wait_until


def _tlog(path):
    """(wall time, message) of every frame in a .tlog, read by pymavlink."""
    m = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while (msg := m.recv_match()) is not None:
        out.append((msg._timestamp, msg))
    return out


@pytest.mark.timeout(300)
@pytest.mark.parametrize("kind", ["udp", "zenoh"])
def test_realtime_telemetry_and_mode_change(kind, tmp_path, systems):
    """Over >= 20 s of vehicle time telemetry comes every 125 ms step and GUIDED from the gcs is acked and flown."""
    system = start_system(transport_string(kind), tmp_path, "sea-trial", realtime=True)
    systems.append(system)
    tail = TlogTail(system.tlog_path)
    mission = wait_until(lambda: first_event(system, lambda e: e["event"] == "mode" and e["mode"] == "mission"),
                         60.0, "the vehicle's mode event MISSION")
    # 8 s of the vehicle's own time in MISSION before the change (the wall clock decides nothing here)
    tail.wait_vehicle_time(mission["t_s"] + 8.0, 120.0)
    n_before = len(system.events())
    system.send("mode cage_tracking")
    ack = wait_until(lambda: first_event(system, lambda e: e["event"] == "ack", n_before), 60.0,
                     "the COMMAND_ACK of the mode change")
    assert ack["accepted"] and ack["command"] == 176
    mode = wait_until(lambda: first_event(system, lambda e: e["event"] == "mode", n_before), 60.0,
                      "the mode event after the change")
    assert mode["mode"] == "cage_tracking" and mode["ardusub"] == "GUIDED"
    tail.wait_vehicle_time(ack["t_s"] + 14.0, 120.0)
    assert all(system.alive(n) for n in ("sim", "agent", "gcs"))
    system.close()

    frames = _tlog(system.tlog_path)
    att = [m for _w, m in frames if m.get_type() == "ATTITUDE"]
    # The vehicle's own clock: one ATTITUDE per 125 ms step, in order, none twice, (almost) none lost.
    stamps_ms = np.array([m.time_boot_ms for m in att])
    span_s = (stamps_ms[-1] - stamps_ms[0]) / 1e3
    assert span_s >= 20.0
    steps = np.diff(stamps_ms)
    assert np.median(steps) == 125 and np.all(steps > 0) and np.all(steps % 125 == 0), steps
    rate_hz = (len(att) - 1) / span_s  # frames per second of vehicle time: 8 when none is lost
    assert 7.6 < rate_hz <= 8.0
    # Taking effect, in the order the gcs recorded frames in and out: compensator states (error-space)
    # appear only after the change, and the reported target follows the heaving cage instead of the
    # fixed 3 m hold depth.
    kinds = [m.get_type() for _w, m in frames]
    i_cmd = next(i for i, (_w, m) in enumerate(frames) if kinds[i] == "COMMAND_LONG" and m.command == 176)
    i_ack = next(i for i, (_w, m) in enumerate(frames) if kinds[i] == "COMMAND_ACK" and m.command == 176)
    assert i_cmd < i_ack
    xcom = [i for i, (_w, m) in enumerate(frames) if kinds[i] == "NAMED_VALUE_FLOAT" and m.name == "XCOM1"]
    xcom_before = [i for i in xcom if i < i_cmd]
    xcom_after = [i for i in xcom if i > i_ack]
    assert not xcom_before and len(xcom_after) > 40
    settled_ms = ack["t_s"] * 1e3 + 500  # half a second of vehicle time after the ack
    targets = [m.z for _w, m in frames if m.get_type() == "POSITION_TARGET_LOCAL_NED" and m.time_boot_ms > settled_ms]
    assert len(targets) > 8 * 13 and np.ptp(targets) > 0.3
    hb = [m for _w, m in frames[i_ack + 1:] if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1]
    assert hb and all(m.custom_mode == Mode.CAGE_TRACKING for m in hb)
    assert all(mavutil.mode_string_v10(m) == "GUIDED" for m in hb)
    kinds_1 = {m.get_type() for _, m in frames if m.get_srcSystem() == 1}
    assert {"LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW", "SCALED_PRESSURE", "VFR_HUD", "NAMED_VALUE_FLOAT",
            "POSITION_TARGET_LOCAL_NED", "STATUSTEXT", "COMMAND_ACK", "MISSION_CURRENT"} <= kinds_1
    hud = [m for _, m in frames if m.get_type() == "VFR_HUD"]
    pos = [m for _, m in frames if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1]
    assert hud[-1].alt == pytest.approx(-pos[-1].z, abs=0.05)
    tr = read_trace(system.trace_path)
    assert tr["t_s"].size >= 160
    # Lateness is the sim bridge's wall-clock verdict (a loaded machine makes steps late); what must
    # hold whatever the load: a step in time applies exactly the planes the vehicle computed for that step
    # (its own log, stamped with the step's time), and a late step applies no planes the vehicle did not
    # compute: it holds the previous planes, or takes the newest command the vehicle computed for an earlier
    # step whose reply came after that step's deadline (the actuator's newest command, sim_bridge.node).
    late = tr["late"].astype(bool)
    assert not late.all()
    # the vehicle's own log as written (in real time it steps on the newest sensor step: a burst of delayed
    # steps is taken as one, so its stamps need not be evenly spaced)
    onboard = np.genfromtxt(system.vehicle_log_path, delimiter=",", names=True, usecols=("t_s", "planes_rad"))
    planes_at = dict(zip(np.round(onboard["t_s"] * 1e3).astype(int), onboard["planes_rad"], strict=True))
    on_time = np.round(tr["t_s"][~late] * 1e3).astype(int)
    assert set(on_time) <= set(planes_at)
    np.testing.assert_allclose(tr["planes_rad"][~late], [planes_at[t] for t in on_time], rtol=0, atol=1e-6)
    steps_ms = np.round(tr["t_s"] * 1e3).astype(int)
    for k in np.flatnonzero(late[1:]) + 1:
        held = tr["planes_rad"][k] == tr["planes_rad"][k - 1]
        earlier = [planes_at[t] for t in steps_ms[:k] if t in planes_at]
        assert held or any(abs(tr["planes_rad"][k] - p) <= 1e-6 for p in earlier), \
            f"late step {k} applied {tr['planes_rad'][k]} rad: neither held nor a command the vehicle computed"


def first_event(system, pred, start: int = 0) -> dict | None:
    """The first of the ground station's events from index ``start`` on for which ``pred`` holds."""
    return next((e for e in system.events()[start:] if pred(e)), None)
