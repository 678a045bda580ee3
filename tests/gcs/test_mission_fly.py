"""The ground station flying a mission (`cagetrack gcs fly`): real processes over loopback UDP,
judged on its own .tlog; a new recording per start; what a restart must leave behind."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import SCENARIO_DIR, load_scenario
from gcs.station.fly import check_restart, next_recording, read_recordings, recordings
from gcs.station.launch import start_system, transport_string

REPO = Path(__file__).resolve().parents[2]
MUST_FAIL = REPO / "docker" / "scenarios" / "must-fail-cage-period.toml"
CLI = [sys.executable, "-m", "cagetrack.app"]


def fly(scenario: str, out: Path, *extra: str) -> subprocess.Popen:
    """Start `cagetrack gcs fly` and wait until its links are open (its ready file)."""
    ready = out / "ready"
    proc = subprocess.Popen([*CLI, "gcs", "fly", scenario, "--out", str(out), "--ready-file", str(ready), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 30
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


def split_tlog(src: Path, out: Path, stop_s: float, start_s: float) -> None:
    """Write src's records stamped up to vehicle time stop_s to flight-01, from start_s to flight-02."""
    data = src.read_bytes()
    conn = mavutil.mavlink_connection(str(src))
    first, second = bytearray(), bytearray()
    t = 0.0
    while (m := conn.recv_match()) is not None:
        # each stamped message goes by its own vehicle time: the cage readings run a few
        # steps ahead of the vehicle's telemetry in the stream, more so on a loaded machine
        if hasattr(m, "time_boot_ms"):
            t = m.time_boot_ms / 1e3
        rec = int(m._timestamp * 1e6).to_bytes(8, "big") + bytes(m.get_msgbuf())
        if t <= stop_s:
            first += rec
        elif t >= start_s:
            second += rec
    assert len(first) + len(second) < len(data)
    (out / "flight-01.tlog").write_bytes(bytes(first))
    (out / "flight-02.tlog").write_bytes(bytes(second))


def test_recordings_around_a_gap_merge_and_pass_the_restart_check(flown, tmp_path):
    """Two recordings with 20 s missing between them merge with the gap seen, and check-restart holds."""
    out, code, _ = flown
    assert code == 0
    split_tlog(out / "mission" / "flight-01.tlog", tmp_path, 75.0, 95.0)
    sc = load_scenario("sea-trial")
    merged = read_recordings(recordings(tmp_path), sc)
    [(gap_from, gap_to)] = merged.gaps()
    assert gap_from == 75.0 and gap_to == 95.0
    assert set(np.unique(merged.source)) == {0, 1}
    assert merged.handoff_s == pytest.approx(40.0)
    assert check_restart(tmp_path, "sea-trial", out / "vehicle" / "trace.csv") == []
    assert check_restart(tmp_path, "sea-trial", min_gap_s=30.0)  # a 20 s gap is not a 30 s one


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
