"""Real-time scheduling of a started system: the agent's and the sim bridge's loops at SCHED_FIFO in real time only.

Read from the kernel (``sched_getscheduler`` of each child's main thread) while the processes run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from cagetrack.node import RT_PRIORITY_DEFAULT, RT_PRIORITY_ENV
from gcs.station.launch import start_system, transport_string


def _fifo_permitted() -> bool:
    """Whether a process here may take SCHED_FIFO (root or CAP_SYS_NICE), tried in a child."""
    code = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=30).returncode == 0


def _policy(pid: int) -> tuple[int, int]:
    return os.sched_getscheduler(pid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0), os.sched_getparam(pid).sched_priority


def _wait_log(system, name: str, text: str, timeout_s: float = 60.0) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        log = system.log_path(name).read_text() if system.log_path(name).exists() else ""
        if text in log:
            return log
        time.sleep(0.1)
    raise AssertionError(f"{text!r} not in the {name} log: {log[-1000:]}")


@pytest.mark.timeout(180)
@pytest.mark.parametrize("realtime", [True, False], ids=["realtime", "lockstep"])
def test_the_loops_run_at_real_time_priority_in_real_time_only(tmp_path, realtime):
    """Real time: the agent and the sim bridge run at SCHED_FIFO priority 10 (where the machine permits it, else
    normally scheduled and said so), the ground station's loop normally scheduled; lockstep: all three normal."""
    system = start_system(transport_string("udp"), tmp_path, "sea-trial", realtime=realtime)
    try:
        _wait_log(system, "sim", "sim bridge: sea-trial")
        time.sleep(1.0)  # (the real-time start's wait for the vehicle's heartbeat is under way or over)
        assert all(system.alive(n) for n in ("gcs", "agent", "sim"))
        policies = {n: _policy(system.procs[n].pid) for n in ("gcs", "agent", "sim")}
    finally:
        system.close()
    normal = (os.SCHED_OTHER, 0)
    assert policies["gcs"] == normal
    if realtime and _fifo_permitted():
        assert policies["agent"] == policies["sim"] == (os.SCHED_FIFO, RT_PRIORITY_DEFAULT)
        assert "SCHED_FIFO priority 10" in system.log_path("agent").read_text()
    else:
        assert policies["agent"] == policies["sim"] == normal
        if realtime:
            assert "not permitted" in system.log_path("agent").read_text()


@pytest.mark.timeout(180)
def test_priority_zero_turns_real_time_scheduling_off(tmp_path, monkeypatch):
    """CAGETRACK_RT_PRIORITY=0: a real-time system's loops are all normally scheduled."""
    monkeypatch.setenv(RT_PRIORITY_ENV, "0")
    system = start_system(transport_string("udp"), tmp_path, "sea-trial", realtime=True)
    try:
        _wait_log(system, "sim", "sim bridge: sea-trial")
        policies = {n: _policy(system.procs[n].pid) for n in ("gcs", "agent", "sim")}
    finally:
        system.close()
    assert set(policies.values()) == {(os.SCHED_OTHER, 0)}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("value", ["fast", "150", "-1"])
def test_a_bad_priority_is_refused_by_name_before_anything_is_made(tmp_path, value):
    """CAGETRACK_RT_PRIORITY not a priority 0..99: the real-time agent and sim bridge exit 2 naming the variable,
    and the agent's onboard log and state folder are not created."""
    env = dict(os.environ, **{RT_PRIORITY_ENV: value})
    log, state = tmp_path / "onboard.csv", tmp_path / "state"
    runs = {
        "agent": [sys.executable, "-m", "cagetrack.app", "agent", "--realtime", "--link", "udp:127.0.0.1:19950",
                  "--log", str(log), "--state-dir", str(state)],
        "sim": [sys.executable, "-m", "cagetrack.app", "sim-bridge", "sea-trial", "--realtime", "--link",
                "udp:127.0.0.1:19950"],
    }
    for name, cmd in runs.items():
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert res.returncode == 2, (name, res.stdout, res.stderr)
        assert RT_PRIORITY_ENV in res.stdout + res.stderr, (name, res.stderr)
    assert not log.exists() and not state.exists()
