"""Zenoh through a router that dies mid-run and comes back on the same port: the three processes carry on."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import SCENARIO_DIR, load_scenario
from gcs.station.demo import read_trace
from gcs.station.launch import free_port, start_system, stop_processes

ROOT = Path(__file__).resolve().parents[2]


def start_router(port: int, log: Path) -> subprocess.Popen:
    """``cagetrack router`` on loopback ``port``, returned once it accepts TCP."""
    fh = open(log, "a")
    proc = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "router", "--listen", f"tcp/127.0.0.1:{port}"],
                            stdout=fh, stderr=fh, stdin=subprocess.DEVNULL, text=True)
    fh.close()
    end = time.monotonic() + 60
    while time.monotonic() < end:
        assert proc.poll() is None, log.read_text()
        try:
            socket.create_connection(("127.0.0.1", port), 0.5).close()
            return proc
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"router not listening on {port}: {log.read_text()}")


def attitude_times_ms(tlog: Path) -> list[int]:
    """The vehicle times (ms) of every ATTITUDE the ground station received, in order."""
    m = mavutil.mavlink_connection(str(tlog), dialect="common")
    out = []
    while (msg := m.recv_match(type="ATTITUDE")) is not None:
        if msg.get_srcSystem() == 1:
            out.append(int(msg.time_boot_ms))
    m.close()
    return out


@pytest.mark.timeout(600)
def test_traffic_resumes_after_router_restart(tmp_path, systems):
    """Killed at the handoff and back 3 s later, the router carries the lockstep run to its end, truth and telemetry."""
    port = free_port()
    router_log = tmp_path / "router.log"
    router = start_router(port, router_log)
    try:
        # the transport is on trial, not the failsafe: a vehicle set to fly on without its ground station
        # (zenoh's reconnect back-off can keep the station away longer than FS_GCS_TIMEOUT)
        scenario = tmp_path / "sea-trial-ride-through.toml"
        scenario.write_text((SCENARIO_DIR / "sea-trial.toml").read_text().replace(
            "[params]", "[params]\nFS_GCS_ENABLE = 0\nFS_SP_PREDICT_S = 600.0", 1))
        system = start_system(f"zenoh:tcp/127.0.0.1:{port}?listen=0", tmp_path, str(scenario))
        systems.append(system)
        # a condition with a guard: raises (naming the logs) on a hang or if the station exits first
        system.wait_event(lambda e: e["event"] == "statustext" and "handoff" in e["text"], 300,
                          "the handoff STATUSTEXT")
        router.kill()  # a crash: no goodbye to the sessions
        router.wait(10)
        killed_t_s = max(e["t_s"] for e in system.events())
        time.sleep(3.0)
        router = start_router(port, router_log)
        assert system.wait_sim(400) == 0, system.log_path("sim").read_text()[-3000:]
        codes = system.close()
    finally:
        stop_processes([router])
    assert codes == {"gcs": 0, "agent": 0, "sim": 0}
    sc = load_scenario("sea-trial")

    # sim-bridge truth: every step taken; equal to the in-process run up to the kill, and after it within
    # 1 mm: the vehicle and the sim may reconnect before the ground station, and then the agent takes a
    # step or two without its setpoint, on the cage model's prediction (seen: 3.4e-6 m)
    tr = read_trace(system.trace_path)
    assert len(tr["t_s"]) == sc.steps and np.all(np.isfinite(tr["depth_m"]))
    diff = np.abs(tr["depth_m"] - run_scenario("sea-trial").depth_m)
    k_kill = round(killed_t_s / sc.dt_s)
    assert np.max(diff[:k_kill]) < 1e-6
    assert np.max(diff) < 1e-3

    # the vehicle's telemetry reached the ground again after the restart, to the last step. Each client
    # retries on zenoh's back-off (1 s, 2 s, 4 s ...), so the ground station may come back seconds after
    # the vehicle and the sim, which meanwhile step on without setpoints: frames of that gap are lost
    # (seen: 1). Once the ground station is back, no frame is lost.
    times = attitude_times_ms(system.tlog_path)
    step_ms = round(sc.dt_s * 1e3)
    after = sorted({t for t in times if t > killed_t_s * 1e3})
    assert after and after[-1] == (sc.steps - 1) * step_ms
    resumed = (after[-1] - after[0]) // step_ms + 1
    assert len(after) >= resumed - 8, f"{resumed - len(after)} of {resumed} steps lost after resuming"
    agent_log = system.log_path("agent").read_text()
    # if the vehicle stepped without setpoints while the ground station was away, the relay came back
    assert "no setpoint stamped" not in agent_log or "setpoints again" in agent_log
