"""An uploaded mission that differs from the thesis plan, flown in lockstep by the three processes, then cleared."""

from __future__ import annotations

import math
import re
import subprocess
import sys

import numpy as np
import pytest

from cagetrack.app import simulate
from cagetrack.mission import MissionItem, read_wpl, thesis_mission, write_wpl
from cagetrack.modes import Mode
from cagetrack.scenario import SCENARIO_DIR, load_scenario
from gcs.recordings.tlog import read_tlog
from gcs.station.demo import read_trace
from gcs.station.launch import start_system, transport_string
from tests.conftest import REPO

#: hold 2.0 m for 10 s, track the cage for 20 s, surface: unlike the thesis plan (3 m for 40 s, then track)
PLAN = (MissionItem("hold_depth", 10.0, 2.0), MissionItem("track_cage", 20.0), MissionItem("surface"))
CLI = [sys.executable, "-m", "cagetrack.app"]


def run_in_process_with_plan(scenario, plan, monkeypatch) -> simulate.Trace:
    """The in-process run of ``scenario`` with ``plan`` uploaded before the first step (the reference)."""
    made = simulate.StepRunner.for_scenario

    def with_plan(sc, *args, **kw):
        runner = made(sc, *args, **kw)
        runner.core.modes.mission.plan = tuple(plan)
        return runner

    with monkeypatch.context() as m:
        m.setattr(simulate.StepRunner, "for_scenario", with_plan)
        return simulate.run_scenario(scenario)


def vehicle_telemetry(tlog) -> tuple[list[tuple[float, int]], dict[float, float], set[int]]:
    """From the station's .tlog: (vehicle time, MISSION_CURRENT seq) in order, CMD_M by vehicle time, modes seen."""
    t_s = math.nan
    current: list[tuple[float, int]] = []
    cmd: dict[float, float] = {}
    modes: set[int] = set()
    for _w, m in read_tlog(tlog):
        if m.get_srcSystem() != 1:
            continue
        kind = m.get_type()
        if kind == "ATTITUDE":
            t_s = m.time_boot_ms / 1e3
        elif kind == "MISSION_CURRENT":
            current.append((t_s, int(m.seq)))  # sent right after the telemetry set of its step
        elif kind == "NAMED_VALUE_FLOAT" and m.name == "CMD_M":
            cmd[m.time_boot_ms / 1e3] = float(m.value)
        elif kind == "HEARTBEAT" and not math.isnan(t_s):
            modes.add(int(m.custom_mode))
    return current, cmd, modes


def operator(*args: str) -> subprocess.CompletedProcess:
    """`cagetrack gcs ...` run to completion."""
    return subprocess.run([*CLI, "gcs", *args], capture_output=True, text=True, timeout=120, cwd=REPO)


@pytest.mark.timeout(600)
def test_uploaded_mission_flies_item_by_item_and_clear_restores_the_thesis_plan(tmp_path, systems, monkeypatch):
    """The uploaded 2 m / track / surface plan is what flies (items, times, commands, truth); clearing it takes."""
    sc_path = tmp_path / "sea-trial-60s.toml"
    sc_path.write_text(re.sub(r"(?m)^duration_s = .*$", "duration_s = 60.0",
                              (SCENARIO_DIR / "sea-trial.toml").read_text()))
    sc = load_scenario(sc_path)
    plan_file = tmp_path / "dive-2m.waypoints"
    write_wpl(PLAN, plan_file)
    transport = transport_string("udp")
    # the station and the vehicle first, the sim later: the mission is on board before the first step
    system = start_system(transport, tmp_path / "run", str(sc_path), sim=False,
                          agent_args=("--peer-timeout", "300", "--startup-timeout", "300"))
    systems.append(system)
    heard = system.wait_event(lambda e: e["event"] == "mode", 240, "the vehicle's first mode")
    assert heard["mode"] == "surface"  # heard, and not flying yet (no sensor step)
    system.send(f"upload {plan_file}")
    up = system.wait_event(lambda e: e["event"] == "mission_upload", 240, "the upload's result")
    assert up["result"] == "accepted", system.events()
    log = open(system.log_path("sim"), "w")
    system.procs["sim"] = subprocess.Popen([*CLI, "sim-bridge", str(sc_path), "--link", transport, "--trace",
                                            str(system.trace_path)], stdout=log, stderr=log, cwd=REPO,
                                           start_new_session=True)
    log.close()
    assert system.wait_sim(400) == 0
    gcs = system.procs["gcs"]
    gcs.send_signal(2)
    assert gcs.wait(timeout=30) == 0

    # the items in order, each entered at its planned vehicle time (MISSION_CURRENT), in mode MISSION all along
    current, cmd, modes = vehicle_telemetry(system.tlog_path)
    assert current == [(0.0, 0), (10.0, 1), (30.0, 2)]
    assert modes == {int(Mode.MISSION)}
    # the depth the vehicle aimed at (its CMD_M telemetry): 2 m, then the cage, then the surface
    t = np.array(sorted(cmd))
    c = np.array([cmd[k] for k in t])
    assert t.size == sc.steps
    np.testing.assert_array_equal(c[t < 10.0], 2.0)
    tracking = (t >= 10.0) & (t < 30.0)
    np.testing.assert_allclose(c[tracking], [sc.cage.depth_m(k) for k in t[tracking]], atol=0.05)
    np.testing.assert_array_equal(c[t >= 30.0], 0.0)
    # the truth: the in-process run of this plan step for step, and nothing like the thesis plan
    truth = read_trace(system.trace_path)
    ref = run_in_process_with_plan(sc_path, PLAN, monkeypatch)
    np.testing.assert_array_equal(truth["t_s"], ref.t_s)
    assert np.max(np.abs(truth["depth_m"] - ref.depth_m)) < 1e-6
    thesis = simulate.run_scenario(sc_path)
    assert np.max(np.abs(truth["depth_m"] - thesis.depth_m)) > 0.5
    assert np.max(truth["depth_m"][truth["t_s"] < 10.0]) < 2.5  # never dived to the thesis's 3 m
    assert truth["depth_m"][-1] < 0.5 * truth["depth_m"][truth["t_s"] == 30.0][0]  # surfacing

    # on the vehicle, after the flight: the plan is the uploaded one; `missions clear` brings back the thesis plan
    listen = f"udpin:127.0.0.1:{transport.rsplit(':', 1)[1]}"
    res = operator("missions", "download", str(tmp_path / "before.waypoints"), "--listen", listen)
    assert res.returncode == 0, res.stderr
    assert tuple(read_wpl(tmp_path / "before.waypoints")) == PLAN
    res = operator("missions", "clear", "--listen", listen)
    assert res.returncode == 0, res.stderr
    res = operator("missions", "download", str(tmp_path / "after.waypoints"), "--listen", listen)
    assert res.returncode == 0, res.stderr
    assert tuple(read_wpl(tmp_path / "after.waypoints")) == thesis_mission(3.0, 40.0)
