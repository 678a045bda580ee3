"""The ground station flying a mission (`cagetrack gcs fly`): real processes over loopback UDP,
judged on its own .tlog; a new recording per start; what a restart must leave behind."""

from __future__ import annotations

import json
import re
import signal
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
from gcs.station.fly import check_restart, next_recording, read_recordings, recordings
from gcs.station.launch import start_system, transport_string

REPO = Path(__file__).resolve().parents[3]
MUST_FAIL = REPO / "docker" / "scenarios" / "must-fail-cage-period.toml"
CLI = [sys.executable, "-m", "cagetrack.app"]


def fly(scenario: str, out: Path, *extra: str) -> subprocess.Popen:
    """Start `cagetrack gcs fly` and wait until its links are open (its ready file)."""
    ready = out / "ready"
    proc = subprocess.Popen([*CLI, "gcs", "fly", scenario, "--out", str(out), "--ready-file", str(ready), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 120  # a guard against a hang (start-up on a loaded machine)
    while not ready.exists() and proc.poll() is None:
        assert time.monotonic() < end, "gcs fly never opened its links"
        time.sleep(0.05)
    return proc


def fly_mission(scenario: str, out: Path, systems: list) -> tuple[int, str]:
    """Ground station (gcs fly), agent and sim bridge in lockstep over UDP; the station's exit and stderr."""
    link = transport_string("udp")
    proc = fly(scenario, out / "mission", "--link", link, "--timeout", "120")
    system = start_system(link, out / "vehicle", scenario, gcs=False)
    systems.append(system)
    try:
        _, err = proc.communicate(timeout=150)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert system.wait_sim(30) == 0
    return proc.returncode, err


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """One sea-trial mission flown by the three processes, the ground station judging it."""
    from gcs.station.launch import System

    out = tmp_path_factory.mktemp("sea-trial")
    started: list[System] = []
    try:
        code, err = fly_mission("sea-trial", out, started)
    finally:
        for s in started:
            s.close(grace_s=3.0)
    return out, code, err


@pytest.mark.timeout(200)
def test_sea_trial_flown_and_judged_on_the_recording(flown):
    """The sea-trial mission passes (exit 0) with the in-process simulation's figures, read from the .tlog."""
    out, code, err = flown
    assert code == 0, err
    doc = json.loads((out / "mission" / "metrics.json").read_text())
    assert doc["passed"] and doc["steps_recorded"] == doc["steps_flown"] == 1200 and doc["gaps_s"] == []
    assert "flight-01.tlog" in doc["flown_by"]
    ref = run_scenario("sea-trial").metrics()
    got = doc["metrics"]
    assert got["handoff_s"] == pytest.approx(40.0)
    assert got["settle_after_handoff_s"] == pytest.approx(ref.settle_after_handoff_s, abs=0.126)
    assert got["saturated_share"] == pytest.approx(ref.saturated_share, abs=1 / 1200)
    assert got["peak_last40_m"] < 1e-5
    for name in ("report.md", "mission.rrd", "trace.csv", "events-01.jsonl"):
        assert (out / "mission" / name).stat().st_size > 0
    # and they hold this flight: the verdict, every step of the trace (header + 1200), the handoff event
    assert "**PASS**" in (out / "mission" / "report.md").read_text()
    assert len((out / "mission" / "trace.csv").read_text().splitlines()) == 1201
    assert "handoff" in (out / "mission" / "events-01.jsonl").read_text()
    # the recording is a .tlog that pymavlink's own reader takes
    conn = mavutil.mavlink_connection(str(out / "mission" / "flight-01.tlog"))
    kinds = set()
    while (m := conn.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED", "STATUSTEXT"} <= kinds


@pytest.mark.timeout(200)
def test_must_fail_mission_exits_1(tmp_path, systems):
    """The 8 s cage against a 20 s design flies to the end and is judged failed: exit 1, report says FAIL."""
    code, err = fly_mission(str(MUST_FAIL), tmp_path, systems)
    assert code == 1, err
    doc = json.loads((tmp_path / "mission" / "metrics.json").read_text())
    assert not doc["passed"]
    assert "**FAIL**" in (tmp_path / "mission" / "report.md").read_text()


def test_scenario_without_criteria_refused_before_flying(tmp_path):
    """A scenario with no [expect] table is bad input (exit 2) and nothing is recorded."""
    sc = tmp_path / "no-expect.toml"
    sc.write_text((SCENARIO_DIR / "sea-trial.toml").read_text().split("[expect]")[0])
    r = subprocess.run([*CLI, "gcs", "fly", str(sc), "--out", str(tmp_path / "m"), "--link",
                        transport_string("udp")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "no [expect]" in r.stderr
    assert not (tmp_path / "m").exists() or not list((tmp_path / "m").glob("*.tlog"))


def test_each_start_records_to_a_new_file(tmp_path):
    """A second start never writes over the first recording; no vehicle in time is exit 3, not a verdict."""
    out = tmp_path / "m"
    out.mkdir()
    (out / "flight-01.tlog").write_bytes(b"earlier recording")
    assert next_recording(out) == 2
    proc = fly("sea-trial", out, "--link", transport_string("udp"), "--startup-timeout", "1")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 3, err
    assert "no vehicle heartbeat" in err
    assert (out / "flight-01.tlog").read_bytes() == b"earlier recording"
    assert [p.name for p in recordings(out)] == ["flight-01.tlog", "flight-02.tlog"]
    assert not (out / "metrics.json").exists()
    assert not (out / "ready").exists()


def vehicle_time_in_tlog(path: Path) -> float:
    """The latest vehicle time (the vehicle's ATTITUDE) of the .tlog as it is on disk now; -1 if none yet."""
    from gcs.recordings.tlog import read_tlog

    if not path.exists():
        return -1.0
    t = -1.0
    for _w, m in read_tlog(path):
        if m.get_type() == "ATTITUDE" and m.get_srcSystem() == 1:
            t = max(t, m.time_boot_ms / 1e3)
    return t


def vehicle_time_in_log(path: Path) -> float:
    """The latest step of the agent's own log (its first column, t_s) as flushed so far; -1 if none."""
    if not path.exists():
        return -1.0
    t = -1.0
    for line in path.read_text().splitlines()[1:]:
        try:
            t = max(t, float(line.split(",", 1)[0]))
        except ValueError:
            pass  # the line being written
    return t


def wait_for(what: str, cond, timeout_s: float) -> None:
    """Poll ``cond()`` until it holds; fail naming ``what`` after ``timeout_s`` (a hang, not a threshold)."""
    end = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < end, f"never: {what}"
        time.sleep(0.2)


@pytest.mark.timeout(600)
def test_ground_station_stopped_mid_flight_and_started_again(tmp_path, systems):
    """`gcs fly` stopped at vehicle time 75 s and started again 15 s later: two recordings around the gap, the
    vehicle tracking through it, the mission judged on both."""
    # settled from 65.5 s, so the last 40 s (70-110 s) are judged on tracking; in real time the
    # mission starts at the first step with a cage setpoint, a step or more late on a loaded
    # machine, so the hand-off is judged within a second of 40 s
    text = re.sub(r"(?m)^duration_s = .*$", "duration_s = 110.0", (SCENARIO_DIR / "sea-trial.toml").read_text())
    sc_path = tmp_path / "sea-trial-110s.toml"
    # the operator stops the station on purpose: the ground failsafe set to continue (its default, surface,
    # would end the mission FS_GCS_TIMEOUT into the gap)
    text = text.replace("[params]", "[params]\nFS_GCS_ENABLE = 0", 1)
    sc_path.write_text(re.sub(r"(?m)^handoff_s = .*$", "handoff_s = [39.9, 41.0]", text))
    sc = load_scenario(sc_path)
    link = transport_string("udp")
    out = tmp_path / "mission"
    first = fly(str(sc_path), out, "--link", link, "--no-rrd")
    # real time: the vehicle flies on its own clock while nobody listens (as the docker gcs-restart case)
    system = start_system(link, tmp_path / "vehicle", str(sc_path), realtime=True, gcs=False)
    systems.append(system)
    try:
        wait_for("vehicle time 75 s in flight-01.tlog", lambda: vehicle_time_in_tlog(out / "flight-01.tlog") >= 75.0,
                 300)
        first.send_signal(signal.SIGTERM)
        _, err1 = first.communicate(timeout=60)
        stopped_s = vehicle_time_in_tlog(out / "flight-01.tlog")
        wait_for("the vehicle 15 s further on", lambda: vehicle_time_in_log(system.vehicle_log_path)
                 >= stopped_s + 15.0, 120)
        assert system.alive("agent") and system.alive("sim")  # nobody waited for the station
        second = fly(str(sc_path), out, "--link", link, "--no-rrd")
        _, err2 = second.communicate(timeout=200)
    finally:
        for proc in (first, locals().get("second")):
            if proc is not None and proc.poll() is None:
                proc.kill()
    assert first.returncode == 3, err1  # stopped before the end: no verdict from the first run
    assert second.returncode == 0, err2  # the mission judged on both recordings, and passed
    assert system.wait_sim(60) == 0
    assert [p.name for p in recordings(out)] == ["flight-01.tlog", "flight-02.tlog"]
    one, two = (read_recordings([p], sc) for p in recordings(out))
    assert one.heartbeats[0] > 0 and two.heartbeats[0] > 0
    assert one.t_s[0] < 1.0 and one.t_s[-1] == stopped_s  # from the start to where the station was stopped
    assert two.t_s[0] >= stopped_s + 15.0  # the second picks the vehicle up where it flew to meanwhile
    assert two.t_s[-1] == pytest.approx((sc.steps - 1) * sc.dt_s)
    assert 40.0 <= one.handoff_s <= 41.0  # in the first recording
    merged = read_recordings(recordings(out), sc)
    [(gap_from, gap_to)] = merged.gaps()
    assert (gap_from, gap_to) == (one.t_s[-1], two.t_s[0])
    assert check_restart(out, str(sc_path), system.trace_path) == []
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["passed"] and [r["file"] for r in doc["recordings"]] == ["flight-01.tlog", "flight-02.tlog"]
    # the vehicle side's truth: every step flown, and tracking through the gap
    truth = read_trace(system.trace_path)
    assert truth["t_s"].size == sc.steps
    away = (truth["t_s"] > gap_from) & (truth["t_s"] < gap_to)
    assert away.sum() >= 15 * 8 - 1 and np.max(np.abs(truth["error_m"][away])) < 0.01


def test_restart_check_fails_without_a_second_recording(flown, tmp_path):
    """One recording only (the station never came back) fails the restart check and says so."""
    out, _, _ = flown
    (tmp_path / "flight-01.tlog").write_bytes((out / "mission" / "flight-01.tlog").read_bytes())
    failures = check_restart(tmp_path, "sea-trial")
    assert failures and "at least 2 recordings" in failures[0]


def test_restart_check_fails_when_a_recording_is_empty(flown, tmp_path):
    """A second recording without vehicle heartbeats or telemetry (vehicle not picked up) fails."""
    out, _, _ = flown
    (tmp_path / "flight-01.tlog").write_bytes((out / "mission" / "flight-01.tlog").read_bytes())
    (tmp_path / "flight-02.tlog").write_bytes(b"")
    failures = check_restart(tmp_path, "sea-trial")
    assert any("flight-02.tlog" in f for f in failures)
