"""The ground station process: operator commands, mission upload, dead peers, the demo."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from cagetrack.mission import MISSION_DIR
from gcs.station.launch import start_system, transport_string
from tests.conftest import short_sea_trial, wait_until

ROOT = Path(__file__).resolve().parents[3]


def _group_alive(pgid: int) -> bool:
    """Whether any process is left in process group ``pgid``."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.timeout(900)
@pytest.mark.parametrize("kind", ["udp", "zenoh"])
def test_operator_commands_upload_and_params(kind, tmp_path, systems):
    """`upload FILE` is accepted by the vehicle; a refused param-set reports the kept value and why."""
    system = start_system(transport_string(kind), tmp_path, "sea-trial", realtime=True)
    systems.append(system)
    # wait_event raises on its guard (a hang) or if the station exits: each wait is a condition, not a verdict
    system.wait_event(lambda e: e["event"] == "mode" and e["mode"] == "mission", 240.0, "the vehicle in MISSION")
    system.send(f"upload {MISSION_DIR / 'sea-trial.waypoints'}")
    up = system.wait_event(lambda e: e["event"] == "mission_upload", 240.0, "the upload's result")
    assert up["result"] == "accepted" and up["items"] == 3
    system.send("param-set PLANES_LIM_RAD 5")
    p = system.wait_event(lambda e: e["event"] == "param" and e["name"] == "PLANES_LIM_RAD", 240.0,
                          "PLANES_LIM_RAD's value after the set")
    assert p["value"] == pytest.approx(0.4)
    system.wait_event(lambda e: e["event"] == "statustext" and "PLANES_LIM_RAD refused" in e["text"], 240.0,
                      "the vehicle's reason for refusing PLANES_LIM_RAD 5")
    system.send("param-get NO_SUCH_PARAM")
    system.wait_event(lambda e: e["event"] == "statustext" and "unknown parameter" in e["text"], 240.0,
                      "the vehicle saying NO_SUCH_PARAM is unknown")
    system.send("fly to the moon")
    err = system.wait_event(lambda e: e["event"] == "command_error", 240.0, "the station refusing 'fly to the moon'")
    assert "unknown command" in err["error"]
    assert all(system.alive(n) for n in ("sim", "agent", "gcs"))


@pytest.mark.timeout(600)
def test_processes_exit_when_their_peer_dies(tmp_path, systems):
    """Killing the sim bridge makes the agent exit on its own, and then the ground station."""
    system = start_system(transport_string("udp"), tmp_path, "sea-trial", realtime=True,
                          agent_args=("--peer-timeout", "2"), gcs_args=("--peer-timeout", "3"))
    systems.append(system)
    system.wait_event(lambda e: e["event"] == "mode" and e["mode"] == "mission", 240.0, "the vehicle in MISSION")
    system.procs["sim"].kill()
    assert system.procs["agent"].wait(timeout=60) == 3
    assert system.procs["gcs"].wait(timeout=60) == 3
    assert "sim bridge silent" in system.log_path("agent").read_text()
    assert "vehicle silent" in system.log_path("gcs").read_text()


@pytest.mark.timeout(200)
def test_demo_flies_sea_trial_and_leaves_a_tlog(tmp_path):
    """`cagetrack demo` prints the table (handoff at 40 s) and leaves a .tlog mavutil can read."""
    out = subprocess.run([sys.executable, "-m", "cagetrack.app", "demo", "--transport", "udp",
                          "--runs", str(tmp_path)], capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "handoff at" in out.stdout and "40.000 s" in out.stdout
    assert "1200 of 1200" in out.stdout
    (tlog,) = tmp_path.glob("demo-*/flight.tlog")
    m = mavutil.mavlink_connection(str(tlog))
    kinds = set()
    while (msg := m.recv_match()) is not None:
        kinds.add(msg.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "SET_POSITION_TARGET_LOCAL_NED", "STATUSTEXT"} <= kinds


@pytest.mark.timeout(120)
def test_demo_ctrl_c_stops_every_process(tmp_path):
    """Ctrl-C (SIGINT to the process group) stops the demo and its three children promptly."""
    p = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "demo", "--realtime", "--transport", "udp",
                          "--runs", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=ROOT, start_new_session=True)
    try:
        def flying() -> bool:
            assert p.poll() is None, "the demo exited before flying"
            return any("mission" in e.read_text() for e in tmp_path.glob("demo-*/events.jsonl"))

        wait_until(flying, 120.0, "the demo's vehicle in MISSION (its events file)", poll_s=0.2)
        os.killpg(p.pid, signal.SIGINT)
        stdout, _ = p.communicate(timeout=60)
        assert "interrupted" in stdout
        wait_until(lambda: not _group_alive(p.pid), 30.0, "every process of the demo's group to end")
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.mark.timeout(240)
def test_two_demos_started_together_both_fly(tmp_path):
    """Two demos started at once on one machine both fly every step: one takes the default port, the other free ones."""
    scenario = short_sea_trial(tmp_path, 15.0)
    cmd = [sys.executable, "-m", "cagetrack.app", "demo", "--transport", "udp", "--runs", str(tmp_path / "runs"),
           "--scenario", str(scenario)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
             for _ in range(2)]
    outs = [p.communicate(timeout=200) for p in procs]
    for p, (stdout, stderr) in zip(procs, outs, strict=True):
        assert p.returncode == 0, stdout + stderr
        assert "120 of 120" in stdout
    assert len(list((tmp_path / "runs").glob("demo-*/flight.tlog"))) == 2


def test_demo_port_lock_planted_as_a_link_is_not_followed(tmp_path, monkeypatch):
    """A symlink planted at the demo's lock path makes the demo give up the default port, and the file it points at
    is never created."""
    import tempfile

    from gcs.station import demo

    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path))
    target = tmp_path / "elsewhere"
    (tmp_path / "cagetrack-demo-port-14550.lock").symlink_to(target)
    with demo.claim_port(14550, 13) as ours:
        assert ours is False
    assert not target.exists()


@pytest.mark.parametrize("args, says", [(["gcs", "record", "--vehicles", "1-300", "--listen", "udpin:127.0.0.1:0"],
                                         "vehicle ids are 1..254"),
                                        (["gcs", "record", "--vehicles", "a,b", "--listen", "udpin:127.0.0.1:0"],
                                         "bad vehicle list"),
                                        (["demo", "--vehicles", "300"], "253")])
def test_bad_fleet_sizes_and_vehicle_lists_are_refused_plainly(tmp_path, args, says):
    """A vehicle list out of MAVLink's ids, not ids at all, or a fleet too big is refused with exit 2 and a message
    naming the limit, before anything is listened on or started."""
    out = subprocess.run([sys.executable, "-m", "cagetrack.app", *args, "--out-dir" if args[0] == "gcs" else "--runs",
                          str(tmp_path)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2, out.stdout + out.stderr
    assert says in out.stderr
    assert not list(tmp_path.iterdir())
