"""Every operator command against live vehicle agents (real processes, real UDP sockets on loopback).

Two vehicles (system ids 1 and 2), each a `cagetrack agent` with its `cagetrack sim-bridge`
in real time, both sending their telemetry to the ground port the operator commands bind.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections import Counter

import pytest

from gcs.operator.fleet_link import FleetLink
from gcs.station.launch import free_port, stop_processes
from tests.conftest import REPO, wait_until

AGENT_CWD = REPO  # where `python -m cagetrack.app agent` / `sim-bridge` come from


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cagetrack.app", *args], cwd=AGENT_CWD, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def fleet():
    """Two real-time vehicles on loopback; yields the operator's listen string."""
    ground = free_port()
    procs = []
    for sysid in (1, 2):
        hil = free_port()
        procs.append(_start("agent", "--link", f"udp:127.0.0.1:{ground}", "--realtime", "--sysid", str(sysid),
                            "--hil", f"udpin:127.0.0.1:{hil}", "--ground", f"udpout:127.0.0.1:{ground}",
                            "--scenario", "sea-trial", "--peer-timeout", "60"))
        procs.append(_start("sim-bridge", "sea-trial", "--link", f"udp:127.0.0.1:{ground}", "--realtime",
                            "--sysid", str(sysid), "--hil", f"udpout:127.0.0.1:{hil}",
                            "--cage", f"udpout:127.0.0.1:{free_port()}", "--peer-timeout", "60"))
    listen = f"udpin:127.0.0.1:{ground}"
    link = FleetLink(listen)
    try:
        for sysid in (1, 2):
            link.wait_heartbeat(sysid, 60.0)
    finally:
        link.close()
    yield listen
    stop_processes(procs, grace_s=10.0)


def gcs(*args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    """Run `cagetrack gcs ...` to completion."""
    # a wide console: rich's tables neither truncate nor wrap their cells
    return subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env={**os.environ, "COLUMNS": "250"})


def test_status_shows_both_vehicles(fleet):
    """`gcs status` lists vehicles 1 and 2 with their mode and depth."""
    res = gcs("status", "--listen", fleet, "--seconds", "2")
    assert res.returncode == 0, res.stderr
    rows = [ln for ln in res.stdout.splitlines() if ln.startswith("│")]
    assert len(rows) == 2 and rows[0].split("│")[1].strip() == "1" and rows[1].split("│")[1].strip() == "2"
    assert all("mission" in r or "depth_hold" in r or "cage_tracking" in r for r in rows)
    # the depth column: a depth in metres where a sea-trial vehicle can be (surface to well below the 3 m cage)
    depths = [float(r.split("│")[4]) for r in rows]
    assert all(0.0 <= d <= 10.0 for d in depths), rows


def test_status_of_an_unknown_vehicle_fails(fleet):
    """Asking for a vehicle nobody heard exits non-zero and names the ones heard."""
    res = gcs("status", "--listen", fleet, "--seconds", "1", "--vehicle", "42")
    assert res.returncode != 0 and "vehicle 42 not heard" in res.stderr and "1, 2" in res.stderr


def test_mode_change_is_acknowledged_and_takes_effect(fleet):
    """`gcs mode depth_hold --vehicle 2` is accepted and vehicle 2's heartbeat then says ALT_HOLD (2); 1 unchanged."""
    res = gcs("mode", "depth_hold", "--vehicle", "2", "--listen", fleet)
    assert res.returncode == 0, res.stderr
    assert "accepted" in res.stdout
    link = FleetLink(fleet)
    try:
        modes: dict[int, int] = {}

        def both_heard() -> bool:
            m = link.recv(0.2)
            if m is not None and m.get_type() == "HEARTBEAT":
                modes[m.get_srcSystem()] = m.custom_mode
            return {1, 2} <= set(modes)

        # a heartbeat of each heard after the acknowledged change (the wall clock decides nothing)
        wait_until(both_heard, 60.0, "a heartbeat from each vehicle", poll_s=0.0)
    finally:
        link.close()
    assert modes[2] == 2 and modes[1] != 2


def test_bad_mode_and_unknown_vehicle_exit_nonzero(fleet):
    """A mode that does not exist, and a vehicle that does not exist, each give a clear error and exit 2."""
    res = gcs("mode", "hover", "--listen", fleet)
    assert res.returncode == 2 and "no such mode 'hover'" in res.stderr
    res = gcs("mode", "surface", "--vehicle", "9", "--wait", "2", "--listen", fleet)
    assert res.returncode == 2 and "no heartbeat from vehicle 9" in res.stderr and "heard: 1, 2" in res.stderr


def test_params_get_set_and_out_of_range_refused(fleet):
    """Set a parameter, read it back; an out-of-range value is refused with the vehicle's reason and the old kept."""
    res = gcs("params", "set", "SP_STALE_S", "2.5", "--vehicle", "1", "--listen", fleet)
    assert res.returncode == 0, res.stderr
    res = gcs("params", "get", "SP_STALE_S", "--vehicle", "1", "--listen", fleet)
    assert res.returncode == 0 and "SP_STALE_S = 2.5" in res.stdout
    res = gcs("params", "set", "PLANES_LIM_RAD", "5", "--vehicle", "1", "--listen", fleet)
    assert res.returncode == 2 and "refused" in res.stderr and "outside" in res.stderr
    res = gcs("params", "get", "PLANES_LIM_RAD", "--vehicle", "1", "--listen", fleet)
    assert "PLANES_LIM_RAD = 0.4" in res.stdout
    res = gcs("params", "get", "NO_SUCH_PARAM", "--vehicle", "1", "--listen", fleet)
    assert res.returncode == 2 and "NO_SUCH_PARAM" in res.stderr


def test_params_list_save_and_load(fleet, tmp_path):
    """`params save` writes every parameter; edited and loaded into vehicle 2 it changes vehicle 2 only."""
    path = tmp_path / "v1.params"
    res = gcs("params", "save", str(path), "--vehicle", "1", "--listen", fleet)
    assert res.returncode == 0, res.stderr
    values = dict(line.split() for line in path.read_text().splitlines())
    assert {"PLANES_LIM_RAD", "HANDOFF_S", "CAGE_PERIOD_S", "ES_GATE_M"} <= set(values)
    listing = gcs("params", "list", "--vehicle", "1", "--listen", fleet)
    assert listing.returncode == 0 and f"{len(values)} parameters" in listing.stdout
    path.write_text(f"HANDOFF_S {float(values['HANDOFF_S']) + 5:g}\n")
    res = gcs("params", "load", str(path), "--vehicle", "2", "--listen", fleet)
    assert res.returncode == 0, res.stderr
    two = gcs("params", "get", "HANDOFF_S", "--vehicle", "2", "--listen", fleet)
    one = gcs("params", "get", "HANDOFF_S", "--vehicle", "1", "--listen", fleet)
    assert f"= {float(values['HANDOFF_S']) + 5:g}" in two.stdout and f"= {float(values['HANDOFF_S']):g}" in one.stdout
    res = gcs("params", "load", str(tmp_path / "missing.params"), "--listen", fleet)
    assert res.returncode == 2 and "not found" in res.stderr


def test_params_load_orders_sets_that_depend_on_each_other(fleet, tmp_path):
    """A file moving vehicle 2's depth window to [30, 60] (DEPTH_MIN_M first, refused until DEPTH_MAX_M is raised)
    loads whole; a file whose DEPTH_MAX_M 45 is below its DEPTH_MIN_M 50 is refused with the vehicle's reason."""
    path = tmp_path / "deep.params"
    path.write_text("DEPTH_MIN_M 30\nHOLD_DEPTH_M 40\nMIS_DEPTH_M 40\nDEPTH_MAX_M 60\n")
    res = gcs("params", "load", str(path), "--vehicle", "2", "--listen", fleet)
    assert res.returncode == 0, res.stderr
    for name, value in (("DEPTH_MIN_M", 30), ("HOLD_DEPTH_M", 40), ("DEPTH_MAX_M", 60)):
        got = gcs("params", "get", name, "--vehicle", "2", "--listen", fleet)
        assert f"{name} = {value}" in got.stdout, got.stdout
    path.write_text("DEPTH_MIN_M 50\nDEPTH_MAX_M 45\n")
    res = gcs("params", "load", str(path), "--vehicle", "2", "--listen", fleet)
    assert res.returncode == 2 and "must be below DEPTH_MAX_M" in res.stderr, res.stderr
    path.write_text("DEPTH_MIN_M 0\nHOLD_DEPTH_M 3\nMIS_DEPTH_M 3\nDEPTH_MAX_M 20\n")  # back as the others expect
    assert gcs("params", "load", str(path), "--vehicle", "2", "--listen", fleet).returncode == 0


SEA_TRIAL = """QGC WPL 110
0\t1\t1\t19\t40\t0\t0\t0\t0\t0\t3\t1
1\t0\t1\t92\t1\t110\t0\t0\t0\t0\t0\t1
2\t0\t1\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""


def test_mission_upload_download_clear_start(fleet, tmp_path):
    """A mission uploaded to vehicle 1 downloads back item for item; clear empties it; start enters MISSION."""
    up = tmp_path / "sea-trial.waypoints"
    up.write_text(SEA_TRIAL)
    res = gcs("missions", "upload", str(up), "--vehicle", "1", "--listen", fleet)
    assert res.returncode == 0 and "3 items uploaded" in res.stdout, res.stderr
    down = tmp_path / "down.waypoints"
    res = gcs("missions", "download", str(down), "--vehicle", "1", "--listen", fleet)
    assert res.returncode == 0, res.stderr

    def rows(text: str) -> list[list[float]]:
        return [[float(x) for x in ln.split()] for ln in text.splitlines()[1:]]

    assert rows(down.read_text()) == rows(SEA_TRIAL)
    res = gcs("missions", "start", "--vehicle", "1", "--listen", fleet)
    assert res.returncode == 0 and "mission started" in res.stdout, res.stderr
    res = gcs("missions", "clear", "--vehicle", "1", "--listen", fleet)
    assert res.returncode == 0 and "cleared" in res.stdout
    res = gcs("missions", "upload", str(tmp_path / "nope.waypoints"), "--listen", fleet)
    assert res.returncode == 2 and "mission file not found" in res.stderr


def test_fixed_setpoint_is_tracked_as_the_target(fleet):
    """`gcs setpoint fixed:3.2 --mode cage_tracking`: accepted once setpoints flow; the vehicle tracks 3.2 m."""
    res = gcs("mode", "cage_tracking", "--vehicle", "1", "--listen", fleet)
    assert res.returncode == 2 and "no cage-depth setpoint" in res.stderr  # refused, with the vehicle's reason
    res = gcs("setpoint", "fixed:3.2", "--vehicle", "1", "--seconds", "3", "--mode", "cage_tracking",
              "--listen", fleet)
    assert res.returncode == 0 and "mode cage_tracking (accepted)" in res.stdout, res.stderr
    lines = res.stdout.splitlines()
    sent = int(lines[-1].split()[0])
    # the mode waited for setpoints to flow (4 first); the sender paces itself on its own clock, one
    # at the start and one per 125 ms for 3 s: never more than 25 (fewer when a loaded machine stalls
    # it, which is not a verdict)
    assert lines.index(next(ln for ln in lines if "mode cage_tracking (accepted)" in ln)) < len(lines) - 1
    assert 4 <= sent <= 1 + 3 * 8
    link = FleetLink(fleet)
    try:
        targets: list[float] = []

        def one_second_of_targets() -> bool:
            m = link.recv(0.2)
            if m is not None and m.get_srcSystem() == 1 and m.get_type() == "POSITION_TARGET_LOCAL_NED":
                targets.append(m.z)
            return len(targets) >= 8  # one per 125 ms step of the vehicle's time

        wait_until(one_second_of_targets, 60.0, "8 POSITION_TARGET_LOCAL_NED frames from vehicle 1", poll_s=0.0)
    finally:
        link.close()
    assert all(abs(z - 3.2) < 0.05 for z in targets), targets
    bad = gcs("setpoint", "sine:3,0.5", "--listen", fleet)
    assert bad.returncode == 2 and "bad setpoint source" in bad.stderr


def test_record_holds_both_vehicles(fleet, tmp_path):
    """`gcs record`, stopped once 3 s of each vehicle's time is on disk, writes a .tlog and an .rrd with both."""
    import signal

    from gcs.recordings.tlog import read_tlog
    from tests.conftest import TlogTail
    from tests.gcs.dashboard.test_dashboard import rrd_rows

    rec = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "gcs", "record", "--listen", fleet,
                            "--out-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           cwd=REPO)
    try:
        tlog = wait_until(lambda: next(iter(tmp_path.glob("*.tlog")), None), 60.0, "the recording's .tlog")
        tail = TlogTail(tlog)
        wait_until(lambda: tail.poll() and all(len(tail.of("ATTITUDE", s)) >= 3 * 8 for s in (1, 2)), 120.0,
                   "3 s (24 steps) of each vehicle's telemetry in the .tlog")
        rec.send_signal(signal.SIGTERM)
        _, err = rec.communicate(timeout=60)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.communicate()
    assert rec.returncode == 0, err
    srcs = Counter(m.get_srcSystem() for _t, m in read_tlog(tlog))
    assert srcs[1] > 50 and srcs[2] > 50
    rows = rrd_rows(tlog.with_suffix(".rrd"))
    assert rows["/vehicles/1/depth/vehicle"] >= 16 and rows["/vehicles/2/depth/vehicle"] >= 16
