"""The sea-trial mission over MAVLink: three processes, lockstep, UDP and Zenoh."""

from __future__ import annotations

import numpy as np
import pytest

from cagetrack.app.simulate import run_scenario
from gcs.station.demo import handoff_from_events, read_trace
from gcs.station.launch import start_system, transport_string


@pytest.mark.timeout(240)
@pytest.mark.parametrize("kind", ["udp", "zenoh"])
def test_sea_trial_lockstep_matches_in_process(kind, tmp_path, systems):
    """Over real sockets the depth trace equals the in-process run to 1e-6 m, handoff at 40 s."""
    system = start_system(transport_string(kind), tmp_path, "sea-trial")
    systems.append(system)
    assert system.wait_sim(180.0) == 0
    assert system.alive("agent") and system.alive("gcs")
    codes = system.close()
    assert codes["agent"] == 0 and codes["gcs"] == 0  # clean stop on SIGINT
    ref = run_scenario("sea-trial")
    tr = read_trace(system.trace_path)
    assert tr["t_s"].size == ref.t_s.size == 1200
    np.testing.assert_array_equal(tr["t_s"], ref.t_s)
    assert np.max(np.abs(tr["depth_m"] - ref.depth_m)) < 1e-6
    assert np.max(np.abs(tr["planes_rad"] - ref.planes_rad)) < 1e-5
    assert handoff_from_events(system.events()) == 40.0
    assert ref.handoff_s == 40.0
    assert system.tlog_path.stat().st_size > 100_000


@pytest.mark.timeout(240)
def test_depth_hold_following_the_cage_lockstep_matches_in_process(tmp_path, systems):
    """fig03 (depth hold whose target follows the cage, set by the agent each step) equals in process to 1e-6 m."""
    system = start_system(transport_string("udp"), tmp_path, "fig03")
    systems.append(system)
    assert system.wait_sim(180.0) == 0
    system.close()
    ref = run_scenario("fig03")
    tr = read_trace(system.trace_path)
    np.testing.assert_array_equal(tr["t_s"], ref.t_s)
    assert np.max(np.abs(tr["depth_m"] - ref.depth_m)) < 1e-6
    assert np.max(np.abs(tr["planes_rad"] - ref.planes_rad)) < 1e-5
    # it did follow: the depth swings with the cage (0.72 m against the cage's 2 m; Figure 3's
    # lag), where an agent ignoring follow_cage holds one depth (swing 0)
    assert np.ptp(tr["depth_m"][tr["t_s"] > 60.0]) > 0.25 * np.ptp(ref.cage_m)
