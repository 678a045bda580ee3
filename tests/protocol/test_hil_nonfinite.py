"""NaN and infinity over the HIL link, both ways: never in the actuator or the plant, never left unanswered.

Fake peers written with pymavlink stand in for the sim bridge (sending a vehicle agent sensor
steps with a non-finite value) and for the vehicle (answering a sim bridge with non-finite planes).
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack import messages as mm
from cagetrack.modes import Mode
from gcs.station.demo import read_trace
from gcs.station.launch import free_port, stop_processes
from tests.protocol.conftest import Capture, from_sim
from vehicle_agent.core import VehicleCore
from vehicle_agent.node import AgentNode

DT_S = 0.125


def _corrupt(frames: list, field: str, value: float) -> list:
    """The three frames of a sensor step with one field set to ``value`` (hil_sensor_msgs refuses NaN)."""
    state, speed, sensor = frames
    if field == "depth":
        sensor.pressure_alt = value
    elif field == "pitch_rate":
        sensor.ygyro = value
    elif field == "pitch":
        state.attitude_quaternion = [value, 0.0, value, 0.0]
    elif field == "depth_rate":
        speed.z = value
    else:
        raise AssertionError(field)
    return [state, speed, sensor]


def step_frames(k: int, bad: tuple[str, float] | None = None) -> list:
    """The sensor step k at 3 m (at rest), optionally with one non-finite field."""
    frames = mm.hil_sensor_msgs(k * DT_S, 3.0, 0.0, 0.0, 0.0)
    return _corrupt(frames, *bad) if bad is not None else frames


BAD = [("depth", math.nan), ("depth", math.inf), ("depth", -math.inf), ("pitch_rate", math.nan),
       ("pitch", math.nan), ("depth_rate", math.inf)]
BAD_IDS = [f"{f}={v}" for f, v in BAD]


@pytest.mark.parametrize("bad", BAD, ids=BAD_IDS)
def test_agent_node_answers_a_nonfinite_step_with_the_failsafe(bad):
    """In process: the step with a non-finite value is still answered, with finite planes (the blind ascent's,
    planes up), and the vehicle is in SURFACE; every step gets exactly one reply."""
    hil, ground = Capture(), Capture()
    node = AgentNode({"hil": hil, "ground": ground}, None, VehicleCore(), lockstep=False, start_mode=Mode.DEPTH_HOLD)
    for k in range(3):
        for f in step_frames(k, bad if k == 1 else None):
            node.handle("hil", from_sim(f))
    replies = [m for m in hil.sent if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert [m.time_usec for m in replies] == [0, 125_000, 250_000]
    assert all(math.isfinite(m.controls[0]) for m in replies)
    assert replies[1].controls[0] < 0  # planes up: positive planes dive ARIES
    assert node.bad_sensor_steps == 1 and node.steps == 3
    assert node.core.mode is Mode.SURFACE
    texts = [m.text for m in ground.sent if m.get_type() == "STATUSTEXT"]
    assert any(m.severity == mm.mav.MAV_SEVERITY_CRITICAL for m in ground.sent if m.get_type() == "STATUSTEXT")
    assert any("failsafe" in t for t in texts)


def _agent(out: Path, base: int, ground_port: int) -> subprocess.Popen:
    log = open(out / "agent.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "agent", "--link", f"udp:127.0.0.1:{base}",
                             "--ground", f"udpout:127.0.0.1:{ground_port}", "--realtime", "--mode", "depth_hold",
                             "--startup-timeout", "900"],
                            stdout=log, stderr=log, stdin=subprocess.DEVNULL, text=True)
    log.close()
    return proc


@pytest.mark.timeout(300)
def test_agent_process_answers_nonfinite_sensor_steps_with_the_failsafe(tmp_path):
    """A fake sim bridge's NaN/inf steps are answered like every other, with finite planes (never left
    unattended); the vehicle reports SURFACE with a critical STATUSTEXT; telemetry stays finite."""
    base, ground_port = free_port(11), free_port()
    proc = _agent(tmp_path, base, ground_port)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ground_port}", source_system=255, source_component=190)
    sim = mavutil.mavlink_connection(f"udpout:127.0.0.1:{base + 10}", source_system=1,
                                     source_component=mm.SIM_COMPID)
    bad_steps = {4 + 3 * i: b for i, b in enumerate(BAD)}  # steps 4, 7, ... each with one bad field
    n = max(bad_steps) + 4
    replies: dict[int, float] = {}
    try:
        assert gcs.wait_heartbeat(timeout=60) is not None, (tmp_path / "agent.log").read_text()
        for k in range(n):
            t_us = mm.us(k * DT_S)
            for f in step_frames(k, bad_steps.get(k)):
                sim.mav.send(f)
            # every step is answered (the first may wait for the agent's HIL link to learn our address)
            end = time.monotonic() + 30.0
            while time.monotonic() < end and t_us not in replies:
                msg = sim.recv_match(type="HIL_ACTUATOR_CONTROLS", blocking=True, timeout=0.2)
                if msg is None and k == 0:
                    for f in step_frames(0):
                        sim.mav.send(f)  # resend step 0 until the agent is listening
                if msg is not None:
                    replies.setdefault(int(msg.time_usec), float(msg.controls[0]))
            assert t_us in replies, f"step {k} not answered"
        depths, texts, modes = [], [], []
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            if (m := gcs.recv_match(type=["LOCAL_POSITION_NED", "STATUSTEXT", "HEARTBEAT"], blocking=True,
                                    timeout=0.1)) is None:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                depths.append(m.z)
            elif m.get_type() == "STATUSTEXT":
                texts.append((m.severity, m.text))
            else:
                modes.append(m.custom_mode)
        assert proc.poll() is None
    finally:
        sim.close()
        gcs.close()
        stop_processes([proc])
    assert all(math.isfinite(p) and abs(p) <= 0.4 for p in replies.values())
    assert replies[mm.us(4 * DT_S)] < 0  # the first bad step: the blind ascent, planes up
    assert depths and all(math.isfinite(z) for z in depths)
    assert modes and modes[-1] == int(Mode.SURFACE)
    assert any(sev == mm.mav.MAV_SEVERITY_CRITICAL and "failsafe" in text for sev, text in texts)


def _short_scenario(path: Path, duration_s: float = 5.0) -> Path:
    path.write_text(f'[scenario]\nname = "short"\nduration_s = {duration_s}\n[vehicle]\ninitial_depth_m = 2.0\n'
                    '[control]\nmode = "depth_hold"\n')
    return path


def _actuator(t_us: int, planes: float):
    """HIL_ACTUATOR_CONTROLS with any planes value (mm.actuator_msg refuses non-finite ones)."""
    v2 = mm.mavlink
    return v2.MAVLink_hil_actuator_controls_message(t_us, [planes] + [0.0] * 15, v2.MAV_MODE_FLAG_HIL_ENABLED, 0)


def test_decode_actuator_refuses_nonfinite_and_out_of_range():
    """Decoding a HIL_ACTUATOR_CONTROLS refuses a NaN, infinite or beyond -1 .. 1 control and keeps the bounds."""
    for bad in (math.nan, math.inf, -math.inf, 1.0001, -5.0):
        with pytest.raises(ValueError):
            mm.decode_actuator(_actuator(0, bad))
    assert mm.decode_actuator(_actuator(125_000, -1.0)) == (125_000, -1.0)
    assert mm.decode_actuator(_actuator(125_000, 1.0)) == (125_000, 1.0)


POISONS = {"nonfinite": {3: math.nan, 10: math.inf, 17: -math.inf, 25: math.nan},
           # finite but beyond any plane's travel: the plant refuses it, so the boundary must first
           "beyond_travel": {5: 5.0, 12: -1.5}}


@pytest.mark.timeout(300)
@pytest.mark.parametrize("poison", POISONS)
def test_sim_bridge_refuses_nonfinite_planes(tmp_path, poison):
    """A fake vehicle's NaN/inf/absurd planes never enter the plant: the sim waits for a good reply, truth finite."""
    scenario = _short_scenario(tmp_path / "short.toml")
    base = free_port(11)
    log_path, trace_path = tmp_path / "sim.log", tmp_path / "trace.csv"
    # the fake vehicle binds the HIL port first, then the sim bridge starts sending to it
    veh = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base + 10}", source_system=1, source_component=1)
    log = open(log_path, "w")
    proc = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "sim-bridge", str(scenario), "--link",
                             f"udp:127.0.0.1:{base}", "--trace", str(trace_path)],
                            stdout=log, stderr=log, stdin=subprocess.DEVNULL, text=True)
    log.close()
    steps = int(5.0 / DT_S)
    planes = {k: 0.05 * math.sin(k / 5.0) for k in range(steps)}
    poisoned = POISONS[poison]
    sent_bad: dict[int, int] = {}
    try:
        end = time.monotonic() + 200
        while proc.poll() is None and time.monotonic() < end:
            msg = veh.recv_match(type="HIL_SENSOR", blocking=True, timeout=0.2)
            if msg is None:
                continue
            k = round(msg.time_usec / 1e6 / DT_S)
            if k in poisoned and sent_bad.get(k, 0) < 2:
                sent_bad[k] = sent_bad.get(k, 0) + 1  # answered non-finite twice, then finite on a resend
                veh.mav.send(_actuator(msg.time_usec, poisoned[k]))
            else:
                veh.mav.send(_actuator(msg.time_usec, planes[k]))
        code = proc.wait(30)
    finally:
        veh.close()
        stop_processes([proc])
    text = log_path.read_text()
    assert code == 0, text[-3000:]
    tr = read_trace(trace_path)
    assert len(tr["t_s"]) == steps
    for col in ("depth_m", "pitch_rad", "pitch_rate_rad_s", "heave_m_s", "depth_rate_m_s", "planes_rad"):
        assert np.all(np.isfinite(tr[col])), col
    # each step ran on the finite planes the vehicle sent for it, never the poisoned ones
    assert np.array_equal(tr["planes_rad"], np.array([np.float32(planes[k]) for k in range(steps)], dtype=float))
    assert sent_bad == {k: 2 for k in poisoned}
    assert text.count("refused actuator reply") == 2 * len(poisoned)
