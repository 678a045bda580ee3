"""Zenoh through a router (the multi-host layout), on loopback: every process a client."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cagetrack.app.simulate import run_scenario
from gcs.station.demo import read_trace
from gcs.station.launch import free_port, start_system
from tests.conftest import wait_until
from tests.protocol.conftest import accepts_tcp

ROOT = Path(__file__).resolve().parents[2]




@pytest.mark.timeout(240)
def test_sea_trial_lockstep_through_a_zenoh_router(tmp_path, systems):
    """With `cagetrack router` in the middle and all three as clients the trace still matches."""
    port = free_port()
    config = ROOT / "docs" / "zenoh-router.json5"
    router = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "router", "--config", str(config),
                               "--listen", f"tcp/127.0.0.1:{port}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        # the router is up once it accepts TCP on its port (the clients fail if they come first)
        wait_until(lambda: router.poll() is not None or accepts_tcp(port), 60.0, "the router to listen")
        assert router.poll() is None, router.stderr.read()
        system = start_system(f"zenoh:tcp/127.0.0.1:{port}?listen=0", tmp_path, "sea-trial")
        systems.append(system)
        assert system.wait_sim(180.0) == 0
        codes = system.close()
        assert codes == {"gcs": 0, "agent": 0, "sim": 0}
        tr = read_trace(system.trace_path)
        assert np.max(np.abs(tr["depth_m"] - run_scenario("sea-trial").depth_m)) < 1e-6
    finally:
        router.terminate()
        router.wait(timeout=10)
