"""The failsafes and the stamp guard over real processes: an agent in real time, fake peers written with pymavlink.

The fake sim bridge is the truth here: it integrates the design model (heave-free, eq 53/54) with the planes
the agent sends, so what the vehicle "does" comes from the sim side, not from the agent's own account.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack import messages as mm
from cagetrack.modes import Mode
from cagetrack.vehicle import design_model, load_coefficients
from gcs.station.launch import free_port, stop_processes
from tests.protocol.conftest import Capture, from_sim

DT_S = 0.125
mav = mm.mav


def _agent(out: Path, base: int, ground_port: int, *args: str) -> subprocess.Popen:
    log = open(out / "agent.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "agent", "--link", f"udp:127.0.0.1:{base}",
                             "--ground", f"udpout:127.0.0.1:{ground_port}", "--realtime", "--mode", "depth_hold",
                             "--startup-timeout", "900", *args],
                            stdout=log, stderr=log, stdin=subprocess.DEVNULL, text=True)
    log.close()
    return proc


class FakeSim:
    """The design model at 8 Hz on the wall clock, sending sensor steps, applying the newest planes it got."""

    def __init__(self, base: int, depth_m: float = 2.0) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{base + 10}", source_system=1,
                                               source_component=mm.SIM_COMPID)
        self.Ad, self.Bd = design_model(load_coefficients("aries")).discretize(DT_S)
        self.x = np.array([0.0, 0.0, depth_m])
        self.planes = 0.0
        self.replies: dict[int, float] = {}  # stamp -> planes, every HIL_ACTUATOR_CONTROLS the agent sent
        self.unprompted: list[tuple[float, int, float]] = []  # (wall, stamp, planes) not echoing a sent step
        self.sent: set[int] = set()
        self.depths: list[tuple[float, float]] = []  # (t_s, true depth)

    def send(self, t_s: float, depth_m: float | None = None, rate_m_s: float | None = None,
             frames: tuple[str, ...] = mm.HIL_STEP_MESSAGES) -> None:
        z = self.x[2] if depth_m is None else depth_m
        rate = -1.41 * self.x[1] if rate_m_s is None else rate_m_s  # zdot = -U theta (design model)
        for f in mm.hil_sensor_msgs(t_s, z, self.x[1], self.x[0], rate):
            if f.get_type() in frames:
                self.conn.mav.send(f)
        self.sent.add(mm.us(t_s))

    def pump(self, until_wall: float) -> None:
        while (left := until_wall - time.monotonic()) > 0:
            m = self.conn.recv_match(type="HIL_ACTUATOR_CONTROLS", blocking=True, timeout=min(left, 0.05))
            if m is None:
                continue
            planes = float(m.controls[0]) * mm.PLANES_FULL_SCALE_RAD
            self.replies.setdefault(int(m.time_usec), planes)
            if int(m.time_usec) not in self.sent:
                self.unprompted.append((time.monotonic(), int(m.time_usec), planes))
            self.planes = planes  # the newest command (as the real-time sim bridge applies it)

    def advance(self, t_s: float) -> None:
        self.x = self.Ad @ self.x + self.Bd.ravel() * self.planes
        self.depths.append((t_s, float(self.x[2])))

    def connect(self) -> None:
        """Step 0 until the agent answers (its HIL link learns our address from the first frames)."""
        end = time.monotonic() + 60
        while 0 not in self.replies and time.monotonic() < end:
            self.send(0.0)
            self.pump(time.monotonic() + 0.3)
        assert 0 in self.replies

    def close(self) -> None:
        self.conn.close()


def _ground(port: int) -> mavutil.mavfile:
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)


_TEXTS: dict[int, mm.StatusTextAssembler] = {}


def _drain(gcs, seconds: float) -> tuple[list, list]:
    """(STATUSTEXTs joined, as (wall, severity, text); HEARTBEATs as (wall, custom_mode)) for ``seconds``."""
    texts, modes = [], []
    asm = _TEXTS.setdefault(id(gcs), mm.StatusTextAssembler())
    end = time.monotonic() + seconds
    while True:
        m = gcs.recv_match(type=["STATUSTEXT", "HEARTBEAT"], blocking=seconds > 0, timeout=0.05)
        if m is None:
            if time.monotonic() >= end:
                break
            continue
        if m.get_type() == "STATUSTEXT":
            texts += [(time.monotonic(), st.severity, st.text) for st in asm.add(m)]
        elif m.get_srcSystem() == 1:
            modes.append((time.monotonic(), m.custom_mode))
    return texts, modes


def _fly(sim: FakeSim, gcs, steps: range, t0_wall: float, bad: dict | None = None, texts=None, modes=None) -> None:
    """Real time: one step every DT_S of wall; ``bad[k]`` gives send() keyword arguments for step k."""
    for k in steps:
        t = k * DT_S
        kw = (bad or {}).get(k, {})
        sim.send(kw.pop("stamp_s", t), **kw)
        deadline = t0_wall + (k + 1) * DT_S
        sim.pump(deadline)
        sim.advance(t)
        if gcs is not None:
            tx, md = _drain(gcs, 0.0)
            if texts is not None:
                texts += tx
            if modes is not None:
                modes += md


@pytest.mark.timeout(300)
def test_a_future_stamped_step_is_refused_and_the_next_good_one_used(tmp_path):
    """One step stamped 1000 s ahead: every later, correctly stamped step is answered and control goes on (the
    fake sim's depth reaches the 3 m target as a run without the fault does); the refusal is said once."""
    base, ground_port = free_port(11), free_port()
    proc = _agent(tmp_path, base, ground_port)
    gcs = _ground(ground_port)
    sim = FakeSim(base, depth_m=2.0)
    texts: list = []
    try:
        assert gcs.wait_heartbeat(timeout=60) is not None
        sim.connect()
        bad = {10: {"stamp_s": 1000.0 + 10 * DT_S}, 30: {"stamp_s": 2000.0}}
        _fly(sim, gcs, range(1, 320), time.monotonic() - DT_S, bad, texts)
        assert proc.poll() is None
    finally:
        sim.close()
        gcs.close()
        stop_processes([proc])
    answered = set(sim.replies)
    good = {mm.us(k * DT_S) for k in range(1, 320) if k not in (10, 30)}
    assert len(good - answered) <= 3  # loopback may lose a datagram, never the rest of the run
    assert mm.us(1000.0 + 10 * DT_S) not in answered and mm.us(2000.0) not in answered
    depths = np.array([z for _, z in sim.depths])
    assert abs(depths[-1] - 3.0) < 0.1  # still regulated: the hold target of depth_hold (HOLD_DEPTH_M)
    refusals = [t for _, _, t in texts if "refused" in t and "FS_TIME_JUMP_S" in t]
    assert len(refusals) == 1  # reported once (one episode), not per frame


@pytest.mark.timeout(300)
def test_a_frozen_depth_is_caught_within_fs_frozen_s(tmp_path):
    """The depth freezes while the depth rate reads 0.3 m/s: the agent's planes go blind (up) and it reports
    SURFACE no later than FS_FROZEN_S (2 s) + one step after the freeze, in vehicle time."""
    base, ground_port = free_port(11), free_port()
    proc = _agent(tmp_path, base, ground_port)
    gcs = _ground(ground_port)
    sim = FakeSim(base, depth_m=2.0)  # on its way to the 3 m hold target when the depth freezes
    texts: list = []
    modes: list = []
    freeze_k = 40
    try:
        assert gcs.wait_heartbeat(timeout=60) is not None
        sim.connect()
        bad = {k: {"depth_m": 2.5, "rate_m_s": 0.3} for k in range(freeze_k, 80)}
        _fly(sim, gcs, range(1, 80), time.monotonic() - DT_S, bad, texts, modes)
        tx, md = _drain(gcs, 1.0)
        texts += tx
        modes += md
    finally:
        sim.close()
        gcs.close()
        stop_processes([proc])
    frozen = [t for _, sev, t in texts if sev == mav.MAV_SEVERITY_CRITICAL and "frozen" in t]
    assert frozen, texts
    # the blind ascent's planes are exactly -FS_BLIND_UP_RAD (0.1 rad up); the product's depth hold may itself ask for
    # planes up on the frozen sensor's jump (it brakes what looks like a fast approach), so "< -0.05" would not tell
    blind = sorted(u for u, p in sim.replies.items() if u >= mm.us(freeze_k * DT_S) and abs(p + 0.1) < 1e-6)
    assert blind, "no planes-up reply after the freeze"
    caught_s = blind[0] / 1e6 - freeze_k * DT_S
    assert 2.0 - 1e-6 <= caught_s <= 2.0 + DT_S + 1e-6
    assert modes[-1][1] == int(Mode.SURFACE)


@pytest.mark.timeout(300)
def test_a_silent_sensor_link_surfaces_and_sends_planes_up_unprompted(tmp_path):
    """The sensor steps stop at 3 m: within FS_SENS_TIMEOUT (2 s) + 1 s the agent reports SURFACE and sends
    HIL_ACTUATOR_CONTROLS on its own, planes up, stamped after the last step; the planes go neutral later."""
    base, ground_port = free_port(11), free_port()
    proc = _agent(tmp_path, base, ground_port)
    gcs = _ground(ground_port)
    sim = FakeSim(base, depth_m=3.0)
    try:
        assert gcs.wait_heartbeat(timeout=60) is not None
        sim.connect()
        _fly(sim, None, range(1, 24), time.monotonic() - DT_S)
        last_us = mm.us(23 * DT_S)
        stopped = time.monotonic()
        texts, modes = [], []
        while time.monotonic() < stopped + 8.0:
            sim.pump(time.monotonic() + 0.1)
            tx, md = _drain(gcs, 0.0)
            texts += tx
            modes += md
        assert proc.poll() is None
    finally:
        sim.close()
        gcs.close()
        stop_processes([proc])
    surface = [w for w, m in modes if m == int(Mode.SURFACE)]
    assert surface and surface[0] - stopped <= 2.0 + 1.0
    own = [(w, u, p) for w, u, p in sim.unprompted if u > last_us]
    assert own and own[0][0] - stopped <= 2.0 + 1.0
    assert own[0][2] < 0  # planes up
    assert len(own) > 20  # sent on the agent's own tick, about 8 a second
    stamps = [u for _, u, _ in own]
    assert stamps == sorted(stamps)  # the vehicle time estimate moves forward
    assert any("sensor step" in t for _, _, t in texts)


@pytest.mark.timeout(300)
def test_ground_heartbeats_stop_and_the_vehicle_surfaces_within_the_timeout(tmp_path):
    """A ground that sends HEARTBEATs then stops: SURFACE (the default FS_GCS_ENABLE) within FS_GCS_TIMEOUT
    (5 s) + 1 s, said as critical; the fake sim's depth then decreases; a heartbeat again clears, mode kept."""
    base, ground_port = free_port(11), free_port()
    proc = _agent(tmp_path, base, ground_port)
    gcs = _ground(ground_port)
    sim = FakeSim(base, depth_m=3.0)
    texts: list = []
    modes: list = []
    try:
        assert gcs.wait_heartbeat(timeout=60) is not None
        sim.connect()
        t0 = time.monotonic() - DT_S
        stopped = 0.0
        for k in range(1, 24):  # 3 s with heartbeats at 4 Hz
            if k % 2 == 0:
                gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                stopped = time.monotonic()  # the last heartbeat sent
            _fly(sim, gcs, range(k, k + 1), t0, None, texts, modes)
        _fly(sim, gcs, range(24, 24 + int(12 / DT_S)), t0, None, texts, modes)
        gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        tx, md = _drain(gcs, 2.0)
        texts += tx
        modes += md
    finally:
        sim.close()
        gcs.close()
        stop_processes([proc])
    surface = [w for w, m in modes if m == int(Mode.SURFACE)]
    assert surface and 5.0 - 0.05 <= surface[0] - stopped <= 5.0 + 1.0  # the vehicle says its new mode at once
    fs = [(w, t) for w, sev, t in texts if sev == mav.MAV_SEVERITY_CRITICAL and "ground heartbeat" in t]
    assert fs and 5.0 - 0.05 <= fs[0][0] - stopped <= 6.0
    after = [z for t, z in sim.depths if t >= (24 + 8 / DT_S) * DT_S]
    assert after[-1] < after[0] - 0.3  # rising toward the surface
    assert any("failsafe cleared" in t for _, _, t in texts)
    assert modes[-1][1] == int(Mode.SURFACE)  # cleared, but the mode stays: the operator re-commands


def _scenario(path: Path, faults: str, duration_s: float, depth_m: float = 2.0) -> Path:
    """Depth hold to the 3 m cage mean from ``depth_m``, with ``faults`` ([[faults]] entries)."""
    path.write_text(f'[scenario]\nname = "{path.stem}"\nduration_s = {duration_s}\n'
                    f'[vehicle]\ninitial_depth_m = {depth_m}\n[cage]\nmean_m = 3.0\namplitude_m = 0.0\n'
                    f'[control]\nmode = "depth_hold"\n{faults}')
    return path


def _vehicle_log(path: Path) -> tuple[np.ndarray, list[str]]:
    import csv

    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return np.array([float(r["t_s"]) for r in rows]), [r["mode"] for r in rows]


@pytest.mark.timeout(300)
def test_a_time_jump_leaves_the_true_depth_within_a_tenth_of_the_fault_free_run(tmp_path, systems):
    """Lockstep, three processes: the step at 5 s is stamped 1000 s late by the sim bridge; the agent refuses
    it and uses the next, so the true depth stays within 0.1 m of the same run without the fault."""
    from gcs.station.demo import read_trace
    from gcs.station.launch import start_system, transport_string

    depths = {}
    for name, faults in (("clean", ""), ("jump", '[[faults]]\nkind = "time_jump"\nat_s = 5.0\nvalue = 1000.0\n')):
        sc = _scenario(tmp_path / f"{name}.toml", faults, 20.0)
        system = start_system(transport_string("udp"), tmp_path / name, str(sc), gcs=False)
        systems.append(system)
        assert system.wait_sim(240.0) == 0, system.log_path("sim").read_text()[-3000:]
        tr = read_trace(system.trace_path)
        depths[name] = np.asarray(tr["depth_m"], dtype=float)
        if name == "jump":
            assert any("time_jump" in str(f) for f in tr["faults"])
            log = system.log_path("agent").read_text()
            assert log.count("refused: beyond FS_TIME_JUMP_S") == 1
        system.close(3.0)
    clean, jump = depths["clean"], depths["jump"]
    assert clean.size == jump.size == 160
    assert clean[-1] == pytest.approx(3.0, abs=0.1)  # the fault-free run reaches its target
    assert np.max(np.abs(jump - clean)) < 0.1


@pytest.mark.timeout(300)
def test_a_cut_ground_link_surfaces_the_vehicle_within_the_timeout_and_it_rises(tmp_path, systems):
    """Real time, three processes: the ground link is cut from 8 to 16 s (sim time); the vehicle's own log shows
    SURFACE within FS_GCS_TIMEOUT (5 s) + 1 s of the cut, the sim bridge's true depth decreases after it, and
    ``gcs check-failsafe``'s rules hold on the ground's .tlog (SURFACE seen once the link is back)."""
    from gcs.station.demo import read_trace
    from gcs.station.launch import start_system, transport_string

    sc = _scenario(tmp_path / "cut.toml", '[params]\nFS_GCS_TIMEOUT = 5.0\n'
                   '[[faults]]\nkind = "link_cut"\nlink = "ground"\nat_s = 8.0\nfor_s = 8.0\n', 26.0, depth_m=3.0)
    system = start_system(transport_string("udp"), tmp_path / "run", str(sc), realtime=True)
    systems.append(system)
    assert system.wait_sim(240.0) == 0, system.log_path("sim").read_text()[-3000:]
    assert system.vehicle_log_path is not None
    time.sleep(0.5)
    t, modes = _vehicle_log(system.vehicle_log_path)
    surface = t[[m == "surface" for m in modes]]
    assert surface.size, system.log_path("agent").read_text()[-3000:]
    # the ground's last heartbeat came up to one period (1 s) before the cut
    assert 8.0 + 5.0 - 1.0 - 0.25 <= surface[0] <= 8.0 + 5.0 + 1.0
    tr = read_trace(system.trace_path)
    ts, depth = np.asarray(tr["t_s"], dtype=float), np.asarray(tr["depth_m"], dtype=float)
    before = depth[(ts > surface[0] - 1.0) & (ts <= surface[0])].mean()
    assert depth[-1] < before - 0.3  # rising toward the surface
    assert "no ground heartbeat for 5 s: surface" in system.log_path("agent").read_text()
    system.close(3.0)
    from gcs.station.fly import check_failsafe

    assert check_failsafe([system.tlog_path], str(sc), system.trace_path, system.vehicle_log_path) == []
    # the check can fail: the same run judged against a 15 s timeout is 10 s early
    late = tmp_path / "late.toml"
    late.write_text(sc.read_text().replace("FS_GCS_TIMEOUT = 5.0", "FS_GCS_TIMEOUT = 15.0"))
    failures = check_failsafe([system.tlog_path], str(late), system.trace_path, system.vehicle_log_path)
    assert len(failures) == 1 and "surface entered" in failures[0]


@pytest.mark.timeout(300)
def test_a_frozen_depth_sensor_surfaces_within_fs_frozen_s_on_the_truth(tmp_path, systems):
    """Lockstep, three processes: the depth sensor freezes at 4 s while the vehicle dives from 2 m to 3 m; SURFACE
    comes FS_FROZEN_S (2 s) later, within a step, every step is answered, and the blind ascent turns the true
    depth round: deepest within 0.5 m of where it was caught, rising at the end."""
    from gcs.station.demo import read_trace
    from gcs.station.launch import start_system, transport_string

    sc = _scenario(tmp_path / "frozen.toml", '[[faults]]\nkind = "sensor_frozen"\nat_s = 4.0\n', 20.0)
    system = start_system(transport_string("udp"), tmp_path / "run", str(sc), gcs=False)
    systems.append(system)
    assert system.wait_sim(240.0) == 0, system.log_path("sim").read_text()[-3000:]
    system.close(3.0)
    t, modes = _vehicle_log(system.vehicle_log_path)
    surface = t[[m == "surface" for m in modes]]
    assert surface.size, system.log_path("agent").read_text()[-3000:]
    assert 4.0 + 2.0 - 0.125 <= surface[0] <= 4.0 + 2.0 + 0.25
    tr = read_trace(system.trace_path)
    ts, depth = np.asarray(tr["t_s"], dtype=float), np.asarray(tr["depth_m"], dtype=float)
    assert not np.any(np.asarray(tr["late"], dtype=bool))  # the planes were never left unattended
    # blind from the frozen value on, the ascent is planned from the last trusted state (at the freeze) while the
    # vehicle was still diving: it checks the dive within half a metre and is rising at the end, slowly
    # (about 0.05 m/s here; see docs/safety.md)
    k0 = int(np.searchsorted(ts, surface[0]))
    after = depth[k0:]
    assert after.max() < depth[k0] + 0.5
    assert depth[-1] < after.max() - 0.25
    assert np.all(np.diff(depth[-40:]) < 0)  # still rising over the last 5 s


@pytest.mark.timeout(300)
def test_nan_depth_never_leaves_the_planes_unattended_on_the_truth(tmp_path, systems):
    """Lockstep, three processes: the depth reads NaN from 5 to 6 s; every step is answered (no step held over by
    the sim bridge), SURFACE comes at the first NaN step and the true depth rises from there."""
    from gcs.station.demo import read_trace
    from gcs.station.launch import start_system, transport_string

    sc = _scenario(tmp_path / "nan.toml", '[[faults]]\nkind = "sensor_nan"\nat_s = 5.0\nfor_s = 1.0\n', 20.0,
                   depth_m=3.0)
    system = start_system(transport_string("udp"), tmp_path / "run", str(sc), gcs=False)
    systems.append(system)
    assert system.wait_sim(240.0) == 0, system.log_path("sim").read_text()[-3000:]
    system.close(3.0)
    tr = read_trace(system.trace_path)
    ts, depth = np.asarray(tr["t_s"], dtype=float), np.asarray(tr["depth_m"], dtype=float)
    assert np.isnan(np.asarray(tr["meas_depth_m"], dtype=float)[(ts >= 5.0) & (ts < 6.0)]).all()
    assert not np.any(np.asarray(tr["late"], dtype=bool))
    t, modes = _vehicle_log(system.vehicle_log_path)
    surface = t[[m == "surface" for m in modes]]
    assert surface.size and surface[0] == pytest.approx(5.0, abs=1e-6)
    k0 = int(np.searchsorted(ts, 5.0))
    assert depth[-1] < depth[k0] - 0.3

def _node(lockstep: bool = False):
    from vehicle_agent.core import VehicleCore
    from vehicle_agent.node import AgentNode

    hil, ground = Capture(), Capture()
    return AgentNode({"hil": hil, "ground": ground}, None, VehicleCore(), lockstep=lockstep,
                     start_mode=Mode.DEPTH_HOLD), hil


def _replies(hil: Capture) -> dict[int, float]:
    return {int(m.time_usec): float(m.controls[0]) for m in hil.sent if m.get_type() == "HIL_ACTUATOR_CONTROLS"}


def test_hil_sensor_missing_is_held_over_then_surfaces_after_fs_sens_timeout_in_real_time():
    """Real time: HIL_SENSOR stops from step 3 while the other frames go on: every step is still answered; the
    steps run on the last depth (a lost frame is no fault) until it has been missing FS_SENS_TIMEOUT (2 s), then
    SURFACE with planes up."""
    node, hil = _node()
    modes = []
    for k in range(40):
        frames = mm.hil_sensor_msgs(k * DT_S, 3.0, 0.0, 0.0, 0.0)
        for f in frames[:2] if k >= 3 else frames:
            node.handle("hil", from_sim(f))
        modes.append(node.core.mode)
    r = _replies(hil)
    assert sorted(r) == [mm.us(k * DT_S) for k in range(38)]  # the last two wait for a newer frame or 0.2 s
    first_surface = modes.index(Mode.SURFACE)
    # step k is taken when step k + 2's frames come (0.25 s newer); missing from step 3, 2 s = 16 steps
    assert (first_surface - 2) * DT_S == pytest.approx(3 * DT_S + 2.0)
    assert r[mm.us((first_surface - 2) * DT_S)] < 0
    assert all(m is Mode.DEPTH_HOLD for m in modes[:first_surface])


def test_a_step_without_hil_sensor_waits_for_the_resend_in_lockstep():
    """Lockstep: a step whose HIL_SENSOR was lost is not taken by wall time (the sim bridge resends it); the
    resent frame completes it and it is answered as usual."""
    from vehicle_agent.node import SENSOR_FRAME_WAIT_S

    node, hil = _node(lockstep=True)
    node.setpoint_source_ok = False  # no ground station: step without setpoints
    for f in mm.hil_sensor_msgs(0.0, 3.0, 0.0, 0.0, 0.0):
        node.handle("hil", from_sim(f))
    frames = mm.hil_sensor_msgs(DT_S, 3.0, 0.0, 0.0, 0.0)
    for f in frames[:2]:
        node.handle("hil", from_sim(f))
    node.failsafe_tick(time.monotonic() + SENSOR_FRAME_WAIT_S + 1.0)
    assert mm.us(DT_S) not in _replies(hil)
    for f in frames:
        node.handle("hil", from_sim(f))
    assert mm.us(DT_S) in _replies(hil) and node.core.mode is Mode.DEPTH_HOLD and node.bad_sensor_steps == 0


def test_fields_updated_zero_is_no_depth_not_depth_zero():
    """A HIL_SENSOR with fields_updated = 0 (pressure_alt 0) is a step without a depth: it runs on the last
    depth (3 m), never 'at 0 m'; the mode stays."""
    node, hil = _node()
    for k in range(3):
        frames = mm.hil_sensor_msgs(k * DT_S, 3.0, 0.0, 0.0, 0.0)
        if k == 2:
            frames[2].fields_updated = 0
            frames[2].pressure_alt = 0.0
        for f in frames:
            node.handle("hil", from_sim(f))
    assert node.bad_sensor_steps == 1 and node.core.mode is Mode.DEPTH_HOLD
    assert node.core.ctx.sample is not None and node.core.ctx.sample.depth_m == 3.0
    assert mm.us(2 * DT_S) in _replies(hil)


def test_a_hil_sensor_reordered_behind_the_next_steps_attitude_is_still_used():
    """Real time: step 2's HIL_SENSOR arrives after step 3's attitude frame (a reorder by one): no failsafe."""
    node, hil = _node()
    frames = [mm.hil_sensor_msgs(k * DT_S, 3.0, 0.0, 0.0, 0.0) for k in range(5)]
    order = [*frames[0], *frames[1], frames[2][0], frames[2][1], frames[3][0], frames[2][2], frames[3][1],
             frames[3][2], *frames[4]]
    for f in order:
        node.handle("hil", from_sim(f))
    assert sorted(_replies(hil)) == [mm.us(k * DT_S) for k in range(5)]
    assert node.core.mode is Mode.DEPTH_HOLD and node.bad_sensor_steps == 0
