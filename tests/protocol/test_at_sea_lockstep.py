"""At-sea missions (noise, buoyancy bias, a slow lossy cage link, the product controller) over the three
processes in lockstep fly the same truth as in process."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import SCENARIO_DIR, Scenario, load_scenario
from gcs.station.demo import handoff_from_events, read_trace
from gcs.station.launch import start_system, transport_string


def at_sea(tmp_path: Path, duration_s: float, handoff_s: float, link: bool) -> Path:
    """at-sea-link (Appendix A noise, 0.7 s setpoint latency, 30 % loss) with a 20 N bias, shortened; without its
    [link] table when ``link`` is False."""
    text = (SCENARIO_DIR / "at-sea-link.toml").read_text().split("[expect]")[0]
    text = re.sub(r"(?m)^duration_s = .*$", f"duration_s = {duration_s!r}", text)
    text = re.sub(r"(?m)^HANDOFF_S = .*$", f"HANDOFF_S = {handoff_s!r}", text)
    text = text.replace("initial_depth_m = 0.0", "initial_depth_m = 0.0\nheave_force_bias_N = 20.0")
    if not link:
        text = re.sub(r"(?s)\[link\].*?(?=\n\[|\Z)", "", text)
    path = tmp_path / "at-sea-lockstep.toml"
    path.write_text(text)
    return path


def fly_and_compare(tmp_path: Path, path: Path, sc: Scenario) -> None:
    """Fly ``path`` over UDP in lockstep and compare its truth with the in-process run of ``sc``."""
    system = start_system(transport_string("udp"), tmp_path / "run", str(path))
    try:
        assert system.wait_sim(180.0) == 0
    finally:
        codes = system.close()
    assert codes["agent"] == 0 and codes["gcs"] == 0
    ref = run_scenario(sc)
    tr = read_trace(system.trace_path)
    assert tr["t_s"].size == ref.t_s.size == sc.steps
    np.testing.assert_array_equal(tr["t_s"], ref.t_s)
    np.testing.assert_array_equal(tr["cage_m"], ref.cage_m)
    assert np.max(np.abs(tr["depth_m"] - ref.depth_m)) < 1e-6
    assert np.max(np.abs(tr["planes_rad"] - ref.planes_rad)) < 1e-5
    assert handoff_from_events(system.events()) == sc.params["HANDOFF_S"] == ref.handoff_s


@pytest.mark.timeout(240)
def test_noisy_heavy_vehicle_lockstep_matches_in_process(tmp_path, systems):
    """Appendix A noise and a 20 N bias, the product controller, 60 s with the handoff at 40 s: over UDP the true
    depth trace equals the in-process run to 1e-6 m, and the truth really was impaired (the bias and the noise move
    the vehicle off the clean run's depth by more than 5 cm)."""
    path = at_sea(tmp_path, 60.0, 40.0, link=False)
    sc = load_scenario(path)
    assert sc.controller == "product" and sc.heave_force_bias_N == 20.0 and sc.noise["depth_m"] > 0
    assert sc.setpoint_latency_s == 0.0 and sc.setpoint_loss == 0.0
    fly_and_compare(tmp_path, path, sc)
    clean = run_scenario(dataclasses.replace(sc, noise={}, heave_force_bias_N=0.0))
    assert np.max(np.abs(run_scenario(sc).depth_m - clean.depth_m)) > 0.05


@pytest.mark.timeout(240)
def test_slow_lossy_link_lockstep_matches_in_process(tmp_path, systems):
    """With the 0.7 s latency and 30 % loss too (6 s, the handoff at 2 s so the setpoints steer), over UDP the true
    depth trace equals the in-process run to 1e-6 m."""
    path = at_sea(tmp_path, 6.0, 2.0, link=True)
    sc = load_scenario(path)
    assert sc.setpoint_latency_s == 0.7 and sc.setpoint_loss == 0.3
    fly_and_compare(tmp_path, path, sc)
