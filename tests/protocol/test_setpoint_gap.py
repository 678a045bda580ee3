"""Late and missing setpoints are the vehicle's problem: it tracks through a dead relay."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from cagetrack.scenario import find_scenario
from gcs.station.demo import read_trace
from gcs.station.launch import start_system, transport_string


@pytest.mark.timeout(150)
def test_tracking_goes_on_when_the_ground_station_dies(tmp_path, systems):
    """Real time: with the relay dead the vehicle keeps following the cage by its internal model."""
    text = find_scenario("fig10").read_text()
    scenario = tmp_path / "fig10-short.toml"
    scenario.write_text(re.sub(r"duration_s = [0-9.]+", "duration_s = 40.0", text))
    system = start_system(transport_string("udp"), tmp_path, str(scenario), realtime=True)
    systems.append(system)
    end = time.monotonic() + 20
    while not any(e["event"] == "mode" and e["mode"] == "cage_tracking" for e in system.events()):
        assert time.monotonic() < end
        time.sleep(0.1)
    time.sleep(24.0)  # past the error-space transient (|e| < 1 cm from about 19 s)
    system.procs["gcs"].kill()
    killed_wall = time.time()
    assert system.wait_sim(40.0) == 0
    assert system.alive("agent")
    log = system.log_path("agent").read_text()
    assert "cage setpoint stale: predicting from the internal cage model" in log
    tr = read_trace(system.trace_path)
    assert tr["t_s"].size == 320
    # the step at which the relay died, from the trace's own clock (one step per 0.125 s)
    elapsed = time.time() - killed_wall
    gap = tr["t_s"] > tr["t_s"][-1] - elapsed + 1.5
    assert gap.sum() > 40  # at least 5 s of flight without setpoints
    assert np.ptp(tr["depth_m"][gap]) > 0.3  # still heaving with the cage, not holding a depth
    assert np.max(np.abs(tr["error_m"][gap])) < 0.05
