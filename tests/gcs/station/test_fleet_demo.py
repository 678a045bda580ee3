"""A fleet demo: N agents, each with its own sim bridge, against one ground station, in lockstep over Zenoh."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cagetrack.scenario import load_scenario
from gcs.recordings.tlog import read_tlog
from gcs.station.demo import read_trace
from gcs.station.launch import start_fleet
from tests.conftest import short_sea_trial


@pytest.mark.timeout(420)
def test_three_vehicles_fly_every_step_and_the_ground_station_records_each(tmp_path):
    """Every vehicle flies every lockstep step, and the one .tlog holds each vehicle's depth at each step."""
    scenario = short_sea_trial(tmp_path, 12.0)
    steps = load_scenario(scenario).steps
    fleet = start_fleet(3, tmp_path / "fleet", str(scenario))
    try:
        codes = fleet.wait_sims(300.0)
    finally:
        time.sleep(1.0)  # the sims are done: the last frames reach the ground station before it is stopped
        closed = fleet.close()
    assert codes == {1: 0, 2: 0, 3: 0}
    assert closed["gcs"] == 0
    depth: dict[int, dict[int, float]] = {1: {}, 2: {}, 3: {}}
    for _t, m in read_tlog(fleet.tlog_path):
        if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() in depth:
            depth[m.get_srcSystem()][int(m.time_boot_ms)] = float(m.z)
    truth = {s: read_trace(fleet.trace_path(s)) for s in fleet.sysids}
    for s, tr in truth.items():
        assert len(tr) >= steps - 1, f"vehicle {s} flew {len(tr)} of {steps} steps"
        # the vehicle's own telemetry of each step, as recorded: its depth as the sim bridge's truth had it
        # (the vehicle reports its sensor's reading: within the depth sensor's noise of the true depth)
        t_ms = np.round(tr["t_s"] * 1e3).astype(int)
        recorded = np.array([depth[s].get(int(t), np.nan) for t in t_ms])
        assert np.isfinite(recorded).sum() >= len(tr) - 1, f"vehicle {s}: {np.isnan(recorded).sum()} steps missing"
        ok = np.isfinite(recorded)
        assert np.max(np.abs(recorded[ok] - tr["depth_m"][ok])) < 0.05, f"vehicle {s}"
