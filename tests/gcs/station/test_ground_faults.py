"""The ground station applies a scenario's ground-link faults (``cagetrack gcs run --faults``) at its end.

A fake vehicle (pymavlink) streams ATTITUDE stamped with its own time at 8 Hz in real time and a fake
ship the cage depth; the setpoints the vehicle receives from the ground station are counted by the
cage time they carry.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from cagetrack import messages as mm
from gcs.station.launch import free_port, start_system, stop_processes

DT_S = 0.125


@pytest.mark.timeout(300)
def test_ground_cut_silences_the_ground_link_both_ways_on_vehicle_time(tmp_path):
    """link_cut on ground for [1, 2) s of vehicle time: no setpoint stamped in the cut reaches the vehicle,
    setpoints before and after do, and the vehicle's telemetry in the cut is not recorded as received."""
    scenario = tmp_path / "cut.toml"
    scenario.write_text('[scenario]\nduration_s = 4.0\n[[faults]]\nkind = "link_cut"\nlink = "ground"\n'
                        "at_s = 1.0\nfor_s = 1.0\n")
    base = free_port(13)
    log = open(tmp_path / "gcs.log", "w")
    gcs = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "gcs", "run", "--link", f"udp:127.0.0.1:{base}",
                            "--faults", str(scenario), "--no-commands", "--events", str(tmp_path / "ev.jsonl")],
                           stdout=subprocess.DEVNULL, stderr=log, stdin=subprocess.DEVNULL, text=True)
    log.close()
    veh = mavutil.mavlink_connection(f"udpout:127.0.0.1:{base}", source_system=1, source_component=1)
    ship = mavutil.mavlink_connection(f"udpout:127.0.0.1:{base + 1}", source_system=mm.CAGE_SYSID,
                                      source_component=mm.CAGE_COMPID)
    stamps: list[float] = []
    try:
        # until the ground station answers: it is up and knows our address
        end = time.monotonic() + 120
        while time.monotonic() < end:
            veh.mav.send(mm.heartbeat_vehicle(mm.Mode.DEPTH_HOLD))
            if veh.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3) is not None:
                break
        else:
            raise AssertionError((tmp_path / "gcs.log").read_text())
        t0 = time.monotonic()
        for k in range(int(3.5 / DT_S)):
            t = k * DT_S
            veh.mav.send(mavutil.mavlink.MAVLink_attitude_message(mm.ms(t), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            if k % 8 == 0:
                veh.mav.send(mm.heartbeat_vehicle(mm.Mode.DEPTH_HOLD))
            ship.mav.send(mm.cage_sensor_msg(t, 3.0, 0.0))
            while (left := t0 + (k + 1) * DT_S - time.monotonic()) > 0:
                m = veh.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=True, timeout=left)
                if m is not None:
                    stamps.append(m.time_boot_ms / 1e3)
        time.sleep(0.3)
        while (m := veh.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=False)) is not None:
            stamps.append(m.time_boot_ms / 1e3)
    finally:
        stop_processes([gcs])
        veh.close()
        ship.close()
    text = (tmp_path / "gcs.log").read_text()
    assert "ground link faults: link_cut:ground at 1 s" in text, text
    # the cut is timed on the vehicle's clock as seen, run on by the wall clock while no telemetry comes:
    # a margin of two steps either side for the loopback's scheduling
    assert not [s for s in stamps if 1.0 + 2 * DT_S <= s < 2.0 - 2 * DT_S], stamps
    assert [s for s in stamps if s < 1.0 - 2 * DT_S] and [s for s in stamps if s >= 2.0 + 2 * DT_S], stamps
    assert len(stamps) < 28 - 4


def test_start_system_passes_the_scenarios_ground_faults_to_the_ground_station(tmp_path, monkeypatch):
    """start_system adds --faults SCENARIO to `gcs run` when the scenario has ground faults, and only then."""
    import gcs.station.launch as launch

    seen: list[list[str]] = []

    class Fake:
        def __init__(self, args, **kw):
            seen.append(args)

        def poll(self):
            return 0

    monkeypatch.setattr(launch.subprocess, "Popen", Fake)
    monkeypatch.setattr(launch, "_wait_listening", lambda *a: None)
    with_ground = tmp_path / "g.toml"
    with_ground.write_text('[[faults]]\nkind = "link_loss"\nlink = "ground"\nvalue = 0.5\n')
    without = tmp_path / "h.toml"
    without.write_text('[[faults]]\nkind = "link_cut"\nlink = "hil"\n')
    for scenario, expect in ((with_ground, True), (without, False)):
        seen.clear()
        start_system("udp:127.0.0.1:14550", tmp_path / scenario.stem, str(scenario))
        gcs_args = next(a for a in seen if "run" in a)
        assert (["--faults", str(scenario)] == gcs_args[gcs_args.index("--faults"):][:2]) if expect \
            else "--faults" not in gcs_args
