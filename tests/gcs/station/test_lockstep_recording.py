"""What the ground station records of a real lockstep mission (three processes over UDP)."""

from __future__ import annotations

import re
import time
from collections import Counter

import pytest

from cagetrack.app.simulate import run_scenario
from cagetrack.messages import GCS_SYSID
from cagetrack.mission import MISSION_DIR
from gcs.recordings.runreport import load_run
from gcs.recordings.tlog import read_tlog
from gcs.station.demo import read_trace
from gcs.station.launch import start_system, transport_string
from tests.conftest import REPO, TlogTail, wait_until
from tests.gcs.dashboard.test_dashboard import blueprint_view_origins, rrd_rows


def protocol_messages() -> dict[str, str]:
    """Message names of docs/protocol.md's message table -> their direction column."""
    out = {}
    text = (REPO / "docs" / "protocol.md").read_text()
    table = text.split("## Messages", 1)[1].split("###", 1)[0]
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or cells[0] in ("message", "---") or set(cells[0]) <= {"-", " "}:
            continue
        first = re.sub(r"\(.*?\)", "", cells[0]).split()[0:]
        names = []
        for word in " ".join(first).replace("/", " ").split():
            if word.startswith("_") and names:  # "PARAM_REQUEST_LIST / _READ" -> PARAM_REQUEST_READ
                word = names[-1].rsplit("_", 1)[0] + word
            if re.fullmatch(r"[A-Z][A-Z0-9_]+", word) and not word.startswith("MAV_CMD"):
                names.append(word)
        for n in names:
            out[n] = cells[1]
    return out


@pytest.mark.timeout(300)
def test_lockstep_mission_recording_holds_every_step_and_the_blueprint(tmp_path, systems):
    """The sea-trial mission in lockstep: the .rrd has vehicles/1/... with one row per step, and the layout."""
    system = start_system(transport_string("udp"), tmp_path, "sea-trial", gcs_args=("--dashboard", "record"))
    systems.append(system)
    assert system.wait_sim(180.0) == 0
    # the last step's telemetry may still be on its way: wait until the gcs has logged all of it
    # (as many frames stamped with the last step's time as with the one before), then stop it
    tail = TlogTail(system.tlog_path)
    last_ms = 1199 * 125

    def step_frames(t_ms: int) -> int:
        return sum(1 for _t, m in tail.records if m.get_srcSystem() == 1 and getattr(m, "time_boot_ms", None) == t_ms)

    wait_until(lambda: tail.poll() and 0 < step_frames(last_ms - 125) <= step_frames(last_ms), 60.0,
               "every frame of the last step in the gcs's .tlog")
    codes = system.close()
    assert codes["gcs"] == 0
    steps = read_trace(system.trace_path)["t_s"].size
    assert steps == 1200
    rrd = system.tlog_path.with_suffix(".rrd")
    rows = rrd_rows(rrd)
    for path in ("depth/vehicle", "error/tracking", "planes/angle", "planes/limit_hi", "planes/limit_lo",
                 "attitude/pitch", "attitude/pitch_rate"):
        assert rows[f"/vehicles/1/{path}"] == steps, path
    # every cage measurement relayed is drawn twice: as the sensor read it and as the setpoint sent
    assert rows["/vehicles/1/depth/cage"] == rows["/vehicles/1/depth/setpoint"] >= steps - 1
    assert rows["/vehicles/1/depth/target"] > 0 and rows["/vehicles/1/mode"] > 0
    assert rows["/vehicles/1/events"] >= 3  # mode, handoff, gate at least
    assert {f"vehicles/1/{p}" for p in ("depth", "error", "planes", "attitude", "mode", "link", "events")} \
        <= max(blueprint_view_origins(rrd), key=len)
    # and the run report from the same .tlog and .rrd: the handoff at 40 s, settling as in process
    ref = run_scenario("sea-trial").metrics()
    for rec in (system.tlog_path, rrd):
        m = load_run(rec)[1].metrics()
        assert m.handoff_s == pytest.approx(40.0, abs=0.13)
        assert m.settle_after_handoff_s == pytest.approx(ref.settle_after_handoff_s, abs=0.26)


@pytest.mark.timeout(300)
def test_tlog_holds_every_ground_message_of_the_protocol(tmp_path, systems):
    """A mission with every operator command: the .tlog parses and holds each message the protocol doc lists."""
    system = start_system(transport_string("udp"), tmp_path, "sea-trial", realtime=True,
                          gcs_args=("--dashboard", "record"))
    systems.append(system)
    # the start mode (MISSION) is entered at the vehicle's first sensor step: from then on it has data (a mode
    # asked for before it is refused, "no sensor data yet": in real time the sim bridge first waits to hear it)
    wait_until(lambda: any(e["event"] == "mode" and e["mode"] == "mission" for e in system.events()), 60.0,
               "the vehicle's start mode")
    n_params = None
    # each command, then its answer observed in the gcs's events (never a fixed sleep)
    for line, answered in (
            ("param-list", lambda e: e["event"] == "param" and e["index"] == e["count"] - 1),
            ("param-get HANDOFF_S", lambda e: e["event"] == "param" and e["name"] == "HANDOFF_S"),
            ("param-set SP_STALE_S 1.5", lambda e: e["event"] == "param" and e["name"] == "SP_STALE_S"
             and e["value"] == 1.5),
            (f"upload {MISSION_DIR / 'sea-trial.waypoints'}",
             lambda e: e["event"] == "mission_upload" and e["result"] == "accepted"),
            ("mode depth_hold", lambda e: e["event"] == "mode" and e["mode"] == "depth_hold"),
            ("set-mode mission", lambda e: e["event"] == "mode" and e["mode"] == "mission")):
        n = len(system.events())
        system.send(line)
        ev = wait_until(lambda n=n, answered=answered: next((e for e in system.events()[n:] if answered(e)), None),
                        60.0, f"the answer to {line!r}")
        n_params = ev["count"] if n_params is None else n_params
    assert n_params > 10
    # link health on the dashboard comes with each vehicle HEARTBEAT (loss) and TIMESYNC answer
    # (latency), about once a second: wait until the gcs has logged at least 6 of each
    tail = TlogTail(system.tlog_path)
    wait_until(lambda: tail.poll() and len([m for m in tail.of("HEARTBEAT", 1) if m.autopilot != 8]) >= 6
               and len([m for m in tail.of("TIMESYNC", 1) if m.tc1 != 0]) >= 6, 120.0,
               "6 vehicle heartbeats and 6 TIMESYNC answers in the .tlog")
    system.close()
    seen = Counter(m.get_type() for _t, m in read_tlog(system.tlog_path))
    doc = protocol_messages()
    ground = {n for n, d in doc.items() if "gcs" in d or "every" in d or d == "both"}
    assert {"SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "PARAM_SET", "MISSION_ITEM_INT", "SET_MODE"} <= ground
    missing = sorted(n for n in ground if seen[n] == 0)
    assert not missing, (missing, seen)
    # the HIL messages stay between sim and vehicle: not the ground station's to record
    assert all(seen[n] == 0 for n in doc if n.startswith("HIL_"))
    # link health on the dashboard: packet loss and the TIMESYNC latency, once a second
    rows = rrd_rows(system.tlog_path.with_suffix(".rrd"))
    assert rows["/vehicles/1/link/latency_ms"] >= 5 and rows["/vehicles/1/link/loss_pct"] >= 5


def gcs_heartbeats_after(path, t_wall: float) -> int:
    """How many of the ground station's own HEARTBEATs stamped after ``t_wall`` the .tlog on disk holds now."""
    if not path.exists():
        return 0
    return sum(1 for t, m in read_tlog(path)
               if t > t_wall and m.get_type() == "HEARTBEAT" and m.get_srcSystem() == GCS_SYSID)


@pytest.mark.timeout(600)
def test_sigkill_of_the_ground_station_keeps_its_tlog_up_to_the_last_flush(tmp_path, systems):
    """SIGKILL `gcs run` while only its 1 Hz heartbeats trickle in: the periodic flush alone got them to disk."""
    import signal

    # the station's vehicle-silence exit far beyond the wait below, so that wait is only a guard
    system = start_system(transport_string("udp"), tmp_path, "sea-trial", realtime=True,
                          gcs_args=("--peer-timeout", "200"))
    systems.append(system)
    wait_until(lambda: any(e["event"] == "mode" for e in system.events()), 60.0, "the vehicle's first mode event")
    TlogTail(system.tlog_path).wait_vehicle_time(4.0, 120.0)  # seconds of 8 Hz telemetry sets on disk
    # freeze the vehicle and the sim: what the station writes from now on is its own heartbeat
    # and TIMESYNC, ~70 bytes a second, far too little to spill the file buffer by itself
    for name in ("agent", "sim"):
        system.procs[name].send_signal(signal.SIGSTOP)
    try:
        t_freeze = time.time()
        # a condition: two of the station's own heartbeats after the freeze reached the disk
        wait_until(lambda: gcs_heartbeats_after(system.tlog_path, t_freeze + 0.2) >= 2, 150.0,
                   "two ground-station heartbeats after the freeze in the .tlog on disk")
        assert system.alive("gcs")  # still the station that wrote them, not one that exited on vehicle silence
        system.procs["gcs"].send_signal(signal.SIGKILL)
        system.procs["gcs"].wait(timeout=30)
    finally:
        for name in ("agent", "sim"):
            system.procs[name].send_signal(signal.SIGCONT)
    frames = list(read_tlog(system.tlog_path))
    assert len(frames) > 8 * 4 * 5
    size = system.tlog_path.stat().st_size
    assert size == sum(8 + len(m.get_msgbuf()) for _t, m in frames)  # whole records only, all parsed
    # only the periodic flush can have put the trickle after the freeze on disk (no buffer spill)
    assert gcs_heartbeats_after(system.tlog_path, t_freeze + 0.2) >= 2, "the trickle after the freeze never hit disk"
