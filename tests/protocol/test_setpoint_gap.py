"""Late and missing setpoints are the vehicle's problem: it tracks through a dead relay."""

from __future__ import annotations

import re

import numpy as np
import pytest

from cagetrack.scenario import find_scenario
from gcs.station.demo import read_trace
from gcs.station.launch import start_system, transport_string
from tests.conftest import TlogTail, wait_until


@pytest.mark.timeout(300)
def test_tracking_goes_on_when_the_ground_station_dies(tmp_path, systems):
    """Real time: with the relay dead the vehicle keeps following the cage by its internal model (the ground
    failsafe set to continue: its default, surface, would end the tracking FS_GCS_TIMEOUT after the death)."""
    text = find_scenario("fig10").read_text()
    scenario = tmp_path / "fig10-short.toml"
    text = re.sub(r"duration_s = [0-9.]+", "duration_s = 40.0", text)
    scenario.write_text(text.replace("[params]\n", "[params]\nFS_GCS_ENABLE = 0\n"))
    system = start_system(transport_string("udp"), tmp_path, str(scenario), realtime=True)
    systems.append(system)
    tracking = wait_until(lambda: next((e for e in system.events()
                                        if e["event"] == "mode" and e["mode"] == "cage_tracking"), None),
                          60.0, "the vehicle's mode event CAGE_TRACKING")
    tail = TlogTail(system.tlog_path)
    # well into the error-space transient, on the vehicle's own clock: the
    # ground station's record of the setpoints it relayed (stamped with the cage measurement's time)
    def relayed_s() -> float:
        tail.poll()
        sps = tail.of("SET_POSITION_TARGET_LOCAL_NED")
        return sps[-1].time_boot_ms / 1e3 if sps else -1.0

    wait_until(lambda: relayed_s() >= tracking["t_s"] + 24.0, 120.0, "setpoints relayed for 24 s of vehicle time")
    system.procs["gcs"].kill()
    # the last setpoint that reached the ground station's log before it died: a lower bound of the
    # last the vehicle got (what was sent after the last flush is unknown, hence the 1.5 s margin)
    last_sp_s = relayed_s()
    assert system.wait_sim(120.0) == 0
    assert system.alive("agent")
    log = system.log_path("agent").read_text()
    assert "cage setpoint stale: predicting from the internal cage model" in log
    assert "no ground heartbeat for 5 s: continuing" in log  # the failsafe said so, and did not act
    tr = read_trace(system.trace_path)
    assert tr["t_s"].size == 320
    gap = tr["t_s"] > last_sp_s + 1.5
    assert gap.sum() > 40  # at least 5 s of flight without setpoints
    assert np.ptp(tr["depth_m"][gap]) > 0.3  # still heaving with the cage, not holding a depth
    # no worse than while the relay lived: the real-time start's phase sets how long the error-space
    # transient lasts (under load it can still be 8 cm at the kill), so the bound is the error before it
    before = (tr["t_s"] > last_sp_s - 5.0) & (tr["t_s"] <= last_sp_s)
    bound_m = max(0.05, float(np.max(np.abs(tr["error_m"][before]))) + 0.01)
    assert np.max(np.abs(tr["error_m"][gap])) < bound_m
