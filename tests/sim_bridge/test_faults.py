"""Fault injection in the sim bridge: each fault changes what the vehicle receives exactly as declared.

A :class:`sim_bridge.node.SimNode` flies a short scenario in lockstep over real UDP sockets
against a fake vehicle (pymavlink, answering each HIL_SENSOR with planes that depend on its
stamp) and a fake ground station counting the cage frames. What the vehicle received is
compared with the sim bridge's truth (the trace's true depth), never with the fault code's output.
"""

from __future__ import annotations

import logging
import math
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError
from cagetrack.link import Inbox, open_links
from cagetrack.node import StopFlag
from cagetrack.scenario import load_scenario
from gcs.operator.inject import inject_failure
from gcs.station.demo import read_trace
from gcs.station.launch import free_port, stop_processes
from sim_bridge.node import SimNode

DT_S = 0.125
mav = mm.mav


def planes_for(stamp_us: int) -> float:
    """The fake vehicle's planes for a step: distinct per stamp, so the trace shows which reply was applied."""
    return round(0.002 * ((stamp_us // 125_000) % 40) + 0.05, 6)


@dataclass
class Received:
    """What the fake vehicle got: each frame as (type, stamp, the channel values it carries)."""

    frames: list[tuple[str, int, dict]] = field(default_factory=list)

    def of(self, kind: str) -> list[tuple[int, dict]]:
        return [(t, v) for k, t, v in self.frames if k == kind]

    def depth_by_stamp(self) -> dict[int, float]:
        return {t: -v["pressure_alt"] for t, v in self.of("HIL_SENSOR")}


def _values(m) -> tuple[int, dict]:
    kind = m.get_type()
    if kind == "HIL_SENSOR":
        return int(m.time_usec), {"pressure_alt": m.pressure_alt, "ygyro": m.ygyro}
    if kind == "HIL_STATE_QUATERNION":
        return int(m.time_usec), {"q": list(m.attitude_quaternion)}
    if kind == "VISION_SPEED_ESTIMATE":
        return int(m.usec), {"z": m.z}
    return -1, {}


class FakeVehicle:
    """Binds the HIL port and answers each HIL_SENSOR with :func:`planes_for` its stamp (optionally gated)."""

    def __init__(self, port: int, hold_at_us: int | None = None, failsafe_planes: float | None = None,
                 hostile_future_planes: float | None = None) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
        self.got = Received()
        self.hold_at_us = hold_at_us  # the reply to this stamp waits for `release`
        self.release = threading.Event()
        self.held = threading.Event()
        self.stop = threading.Event()
        # like a vehicle in failsafe: planes sent unprompted, stamped with the last sensor step it had,
        # once the attitude runs two steps ahead of the sensor
        self.failsafe_planes = failsafe_planes
        # beside each reply, one stamped 1000 s ahead (as a stranger on the port might send)
        self.hostile_future_planes = hostile_future_planes
        self.last_sensor_us = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None or m.get_type() == "BAD_DATA":
                continue
            t, v = _values(m)
            self.got.frames.append((m.get_type(), t, v))
            if m.get_type() == "HIL_STATE_QUATERNION" and self.failsafe_planes is not None \
                    and t > self.last_sensor_us + 200_000:
                self.conn.mav.send(mm.actuator_msg(self.last_sensor_us, self.failsafe_planes))
            if m.get_type() == "HIL_SENSOR":
                self.last_sensor_us = t
                if t == self.hold_at_us:
                    self.held.set()
                    self.release.wait(20)
                self.conn.mav.send(mm.actuator_msg(t, planes_for(t)))
                if self.hostile_future_planes is not None:
                    self.conn.mav.send(mm.actuator_msg(t + 1_000_000_000, self.hostile_future_planes))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.conn.close()


class FakeGround:
    """Binds the cage port and keeps the cage frames' stamps (ms)."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        self.stamps_ms: list[int] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            m = self.conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.05)
            if m is not None:
                self.stamps_ms.append(int(m.time_boot_ms))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.conn.close()


def scenario_file(tmp_path: Path, faults: str, duration_s: float = 3.0) -> Path:
    p = tmp_path / "faulty.toml"
    p.write_text(f'[scenario]\nname = "faulty"\nduration_s = {duration_s}\n[vehicle]\ninitial_depth_m = 2.0\n'
                 f'[control]\nmode = "depth_hold"\n{faults}')
    return p


@dataclass
class Run:
    code: int
    node: SimNode
    vehicle: Received
    cage_ms: list[int]
    wall_s: float

    def truth(self, column: str) -> np.ndarray:
        return np.asarray(self.node.trace.build()[column], dtype=float)


def fly(tmp_path: Path, faults: str, duration_s: float = 3.0, during=None, hold_at_s: float | None = None,
        resend_s: float = 0.3, lockstep: bool = True, failsafe_planes: float | None = None,
        control: str | None = None, hostile_future_planes: float | None = None) -> Run:
    """Fly the scenario in lockstep against the fakes; ``during(base_port)`` runs once the fake vehicle holds."""
    sc = load_scenario(scenario_file(tmp_path, faults, duration_s))
    base = free_port(13)
    veh = FakeVehicle(base + 10, None if hold_at_s is None else mm.us(hold_at_s), failsafe_planes,
                      hostile_future_planes)
    gnd = FakeGround(base + 1)
    inbox = Inbox()
    links = open_links("sim", f"udp:127.0.0.1:{base}", inbox,
                       {"hil": (1, mm.SIM_COMPID), "cage": (mm.CAGE_SYSID, mm.CAGE_COMPID)})
    links.update(open_links("sim-control", f"udp:127.0.0.1:{base}", inbox, {"control": (1, mm.SIM_COMPID)},
                            overrides={"control": control} if control else None))
    node = SimNode(links, inbox, sc, lockstep=lockstep, resend_s=resend_s, peer_timeout_s=30.0)
    helper = None
    if during is not None:
        def go() -> None:
            veh.held.wait(30)
            try:
                during(base)
            finally:
                veh.release.set()
        helper = threading.Thread(target=go, daemon=True)
        helper.start()
    t0 = time.monotonic()
    try:
        code = node.run(StopFlag())
        wall = time.monotonic() - t0
        time.sleep(0.2)  # the last frames on their way
    finally:
        for lk in links.values():
            lk.close()
        veh.close()
        gnd.close()
    if helper is not None:
        helper.join(5)
    return Run(code, node, veh.got, gnd.stamps_ms, wall)


def step_of(stamp_us: int) -> int:
    return round(stamp_us / 125_000)


def window(at_s: float, for_s: float, n: int) -> np.ndarray:
    t = np.arange(n) * DT_S
    return (t >= at_s - 1e-9) & (t < at_s + for_s - 1e-9)


def f32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(float)


# --- sensor faults ------------------------------------------------------------------------

def test_bias_step_adds_the_value_to_the_depth_received_inside_its_window_only(tmp_path):
    """sensor_bias: the vehicle receives true depth + value from at_s for for_s, true depth before and after."""
    run = fly(tmp_path, '[[faults]]\nkind = "sensor_bias"\nat_s = 1.0\nfor_s = 1.0\nvalue = 0.5\n')
    assert run.code == 0
    depth = run.truth("depth_m")
    got = run.vehicle.depth_by_stamp()
    n = len(depth)
    assert sorted(got) == [mm.us(k * DT_S) for k in range(n)]
    inside = window(1.0, 1.0, n)
    received = np.array([got[mm.us(k * DT_S)] for k in range(n)])
    expected = -f32(-(depth + 0.5 * inside))  # pressure_alt = -depth, in float32
    assert np.allclose(received, expected, atol=1e-6), (received, expected)
    assert inside.sum() == 8
    # truth untouched: the planes the vehicle sent were applied step by step
    assert np.allclose(run.truth("planes_rad"), [f32(planes_for(mm.us(k * DT_S))) for k in range(n)])
    assert np.allclose(run.truth("meas_depth_m"), depth + 0.5 * inside)
    labels = list(run.node.trace.build()["faults"])
    assert labels == ["sensor_bias:depth_m" if i else "none" for i in inside]


def test_frozen_depth_repeats_the_last_value_sent_while_the_true_depth_moves(tmp_path):
    """sensor_frozen: from at_s the depth received is the one sent at the step before, though truth moves on."""
    run = fly(tmp_path, '[[faults]]\nkind = "sensor_frozen"\nat_s = 1.0\nfor_s = 1.0\n')
    depth = run.truth("depth_m")
    got = run.vehicle.depth_by_stamp()
    k0, k1 = 8, 16
    before = got[mm.us((k0 - 1) * DT_S)]
    assert abs(before - depth[k0 - 1]) < 1e-6
    for k in range(k0, k1):
        assert got[mm.us(k * DT_S)] == before
    assert abs(depth[k1 - 1] - depth[k0 - 1]) > 1e-3  # the truth did move
    for k in range(k1, len(depth)):
        assert abs(got[mm.us(k * DT_S)] - depth[k]) < 1e-6


def test_stuck_pitch_rate_is_the_value_sent(tmp_path):
    """sensor_stuck on pitch_rate_rad_s: HIL_SENSOR.ygyro is the declared value in the window, the truth elsewhere."""
    run = fly(tmp_path, '[[faults]]\nkind = "sensor_stuck"\nchannel = "pitch_rate_rad_s"\nat_s = 0.5\nfor_s = 1.0'
              '\nvalue = 0.25\n')
    q = run.truth("pitch_rate_rad_s")
    inside = window(0.5, 1.0, len(q))
    for t, v in run.vehicle.of("HIL_SENSOR"):
        k = step_of(t)
        assert v["ygyro"] == pytest.approx(0.25 if inside[k] else q[k], abs=1e-6)


def test_nan_depth_is_sent_raw_and_the_truth_stays_finite(tmp_path):
    """sensor_nan: pressure_alt is NaN in the window (the trace's meas_depth_m too); the true depth stays finite."""
    run = fly(tmp_path, '[[faults]]\nkind = "sensor_nan"\nat_s = 1.0\nfor_s = 0.5\n')
    assert run.code == 0
    n = len(run.truth("depth_m"))
    inside = window(1.0, 0.5, n)
    got = dict(run.vehicle.of("HIL_SENSOR"))
    for k in range(n):
        assert math.isnan(got[mm.us(k * DT_S)]["pressure_alt"]) == bool(inside[k])
    assert np.all(np.isfinite(run.truth("depth_m")))
    assert np.array_equal(np.isnan(run.truth("meas_depth_m")), inside)


def test_dropout_withholds_hil_sensor_while_the_other_frames_arrive_and_lockstep_goes_on(tmp_path):
    """sensor_dropout: no HIL_SENSOR in the window, the other two frames still come; each such step is
    late with the planes held, and the run completes without waiting for the peer time-out."""
    run = fly(tmp_path, '[[faults]]\nkind = "sensor_dropout"\nat_s = 1.0\nfor_s = 1.0\n')
    assert run.code == 0
    n = len(run.truth("depth_m"))
    inside = window(1.0, 1.0, n)
    sensor = {step_of(t) for t, _ in run.vehicle.of("HIL_SENSOR")}
    state = {step_of(t) for t, _ in run.vehicle.of("HIL_STATE_QUATERNION")}
    speed = {step_of(t) for t, _ in run.vehicle.of("VISION_SPEED_ESTIMATE")}
    assert sensor == {k for k in range(n) if not inside[k]}
    assert state == speed == set(range(n))
    late = np.asarray(run.node.trace.build()["late"], dtype=bool)
    assert np.array_equal(late, inside) and run.node.late_steps == 8
    planes = run.truth("planes_rad")
    assert np.all(planes[inside] == planes[7])  # the actuator kept the last command
    assert run.wall_s < 15.0  # did not sit out the 30 s peer time-out


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_planes_sent_unprompted_while_the_sensor_is_silent_are_applied(tmp_path, lockstep):
    """While HIL_SENSOR is withheld, planes the vehicle sends unprompted (stamped with its last sensor step)
    are applied as an actuator would: the newest command received since the last one applied."""
    run = fly(tmp_path, '[[faults]]\nkind = "sensor_dropout"\nat_s = 1.0\nfor_s = 1.0\n', lockstep=lockstep,
              failsafe_planes=-0.3)
    assert run.code == 0
    planes = run.truth("planes_rad")
    assert planes[8] == pytest.approx(planes_for(mm.us(7 * DT_S)), abs=1e-6)  # nothing new yet: held
    assert np.allclose(planes[10:16], -0.3, atol=1e-6), planes
    if lockstep:
        assert np.allclose(planes[9:16], -0.3, atol=1e-6)
        assert np.allclose(planes[16:], [planes_for(mm.us(k * DT_S)) for k in range(16, len(planes))], atol=1e-6)


def test_actuator_replies_stamped_in_the_future_are_refused_never_applied_nor_kept(tmp_path, caplog):
    """Replies stamped 1000 s ahead of the step flown are refused: the dropout still applies the vehicle's
    unprompted planes, the replies book stays small, and the refusals are logged a burst, then one a second."""
    with caplog.at_level(logging.WARNING, logger="sim"):
        run = fly(tmp_path, '[[faults]]\nkind = "sensor_dropout"\nat_s = 1.0\nfor_s = 1.0\n', failsafe_planes=-0.3,
                  hostile_future_planes=0.4)
    assert run.code == 0
    planes = run.truth("planes_rad")
    assert np.allclose(planes[10:16], -0.3, atol=1e-6), planes
    assert not np.any(np.isclose(planes, 0.4, atol=1e-6))
    assert len(run.node.replies) <= 2
    refused = [r for r in caplog.records if "refused actuator reply" in r.getMessage()]
    assert 1 <= len(refused) <= run.node._refusals.burst + int(run.wall_s) + 1  # a burst, then one a second


def test_time_jump_shifts_the_one_steps_stamp_and_its_reply_is_applied(tmp_path):
    """time_jump without for_s: only the step at at_s goes out stamped value s later; the reply to that
    stamp is the planes applied at that step."""
    run = fly(tmp_path, '[[faults]]\nkind = "time_jump"\nat_s = 1.0\nvalue = 1000.0\n')
    stamps = sorted({t for t, _ in run.vehicle.of("HIL_SENSOR")})
    n = len(run.truth("depth_m"))
    expected = sorted({mm.us(k * DT_S) for k in range(n) if k != 8} | {mm.us(1.0 + 1000.0)})
    assert stamps == expected
    assert run.truth("planes_rad")[8] == pytest.approx(planes_for(mm.us(1001.0)), abs=1e-6)
    assert run.truth("planes_rad")[9] == pytest.approx(planes_for(mm.us(9 * DT_S)), abs=1e-6)


# --- link faults ----------------------------------------------------------------------------

def test_hil_cut_silences_the_vehicle_link_and_lockstep_does_not_hang(tmp_path):
    """link_cut on hil: the vehicle receives no frame of the steps in the window; the sim holds the planes,
    counts them late and finishes."""
    run = fly(tmp_path, '[[faults]]\nkind = "link_cut"\nlink = "hil"\nat_s = 1.0\nfor_s = 1.0\n')
    assert run.code == 0
    n = len(run.truth("depth_m"))
    inside = window(1.0, 1.0, n)
    seen = {step_of(t) for k, t, _ in run.vehicle.frames if t >= 0}
    assert seen == {k for k in range(n) if not inside[k]}
    assert run.node.late_steps == 8
    assert np.all(run.truth("planes_rad")[inside] == run.truth("planes_rad")[7])


def test_hil_cut_to_the_end_finishes_the_run(tmp_path):
    """A cut without for_s lasts to the end; the run still completes (each silent step waits resend_s only)."""
    run = fly(tmp_path, '[[faults]]\nkind = "link_cut"\nlink = "hil"\nat_s = 0.5\n', duration_s=2.0, resend_s=0.1)
    assert run.code == 0 and run.node.late_steps == 12


def test_hil_duplicate_sends_every_frame_twice(tmp_path):
    """link_duplicate on hil: each frame of the steps in the window arrives twice, once outside it."""
    run = fly(tmp_path, '[[faults]]\nkind = "link_duplicate"\nlink = "hil"\nat_s = 1.0\nfor_s = 1.0\n')
    n = len(run.truth("depth_m"))
    inside = window(1.0, 1.0, n)
    for kind in mm.HIL_STEP_MESSAGES:
        counts = np.bincount([step_of(t) for t, _ in run.vehicle.of(kind)], minlength=n)
        assert np.array_equal(counts, np.where(inside, 2, 1)), kind


def test_hil_loss_drops_about_the_declared_share_reproducibly(tmp_path):
    """link_loss 0.5 on hil: about half the datagrams (both ways) are lost in the window, none outside;
    the same seed loses the same frames."""
    faults = '[[faults]]\nkind = "link_loss"\nlink = "hil"\nat_s = 0.0\nfor_s = 2.0\nvalue = 0.5\n'
    run = fly(tmp_path, faults, resend_s=0.05)
    n = len(run.truth("depth_m"))
    inside = window(0.0, 2.0, n)
    got = {(k, step_of(t)) for k, t, _ in run.vehicle.frames if t >= 0}
    outside_steps = [k for k in range(n) if not inside[k]]
    assert all((kind, k) in got for kind in mm.HIL_STEP_MESSAGES for k in outside_steps)
    share = 1 - sum((kind, k) in got for kind in mm.HIL_STEP_MESSAGES for k in range(n) if inside[k]) / (3 * 16)
    assert 0.25 < share < 0.75, share
    assert run.node.impairments["hil"].dropped > 0


def test_hil_latency_delays_both_ways_by_the_declared_sim_time(tmp_path):
    """link_latency 0.25 s on hil (both directions at the sim's end): a reply reaches the plant 4 steps
    (0.5 s of sim time) after its step was measured."""
    run = fly(tmp_path, '[[faults]]\nkind = "link_latency"\nlink = "hil"\nat_s = 0.0\nvalue = 0.25\n')
    planes = run.truth("planes_rad")
    for k in range(4, len(planes)):
        assert planes[k] == pytest.approx(planes_for(mm.us((k - 4) * DT_S)), abs=1e-6), k
    assert np.all(planes[:4] == 0.0)


def test_hil_reorder_swaps_frames_and_loses_none(tmp_path):
    """link_reorder on hil: the frames in the window arrive out of their sending order, each exactly once."""
    run = fly(tmp_path, '[[faults]]\nkind = "link_reorder"\nlink = "hil"\nat_s = 1.0\nfor_s = 1.0\n')
    n = len(run.truth("depth_m"))
    order = {k: i for i, k in enumerate(mm.HIL_STEP_MESSAGES)}
    seq = [(t, order[k]) for k, t, _ in run.vehicle.frames if k in order]
    assert sorted(seq) == sorted({(mm.us(k * DT_S), i) for k in range(n) for i in range(3)})  # each once
    inversions = [(a, b) for a, b in zip(seq, seq[1:], strict=False) if b < a]
    assert inversions and all(1.0 <= a[0] / 1e6 < 2.0 + DT_S for a, _ in inversions)


def test_cage_cut_stops_the_cage_depth_to_the_ground_station(tmp_path):
    """link_cut on cage: no cage depth stamped in the window reaches the ground station; the rest does."""
    run = fly(tmp_path, '[[faults]]\nkind = "link_cut"\nlink = "cage"\nat_s = 1.0\nfor_s = 1.0\n')
    n = len(run.truth("depth_m"))
    inside = window(1.0, 1.0, n)
    steps = {round(ms / 125) for ms in run.cage_ms}
    assert {k for k in range(n) if not inside[k]} <= steps
    assert not steps & {k for k in range(n) if inside[k]}


# --- live command ---------------------------------------------------------------------------

def test_live_inject_failure_is_acknowledged_and_applied_from_the_next_step(tmp_path):
    """INJECT_FAILURE (BARO, WRONG, 0.3) over the control socket is ACCEPTED; from the next step on the
    vehicle receives true depth + 0.3; an unknown unit is UNSUPPORTED; BARO OK clears it again."""
    results: list[str] = []

    def during(base: int) -> None:
        link = f"udp:127.0.0.1:{base}"
        results.append(inject_failure(link, "depth", "wrong", value=0.3))
        results.append(inject_failure(link, "101", "off"))  # FAILURE_UNIT_SYSTEM_MOTOR
        results.append(inject_failure(link, "link", "off", instance="2"))  # no such link at this end
        results.append(inject_failure(link, "time", "stuck"))

    run = fly(tmp_path, "", during=during, hold_at_s=1.0)
    assert results == ["ACCEPTED", "UNSUPPORTED", "DENIED", "UNSUPPORTED"]
    depth = run.truth("depth_m")
    got = run.vehicle.depth_by_stamp()
    for k in range(len(depth)):
        bias = 0.3 if k >= 9 else 0.0
        assert got[mm.us(k * DT_S)] == pytest.approx(float(np.float32(depth[k] + bias)), abs=1e-6), k
    assert run.node.injections == 1


def test_a_flood_of_live_injections_is_capped_and_the_rest_denied(tmp_path):
    """MAX_LIVE_FAULTS + 2 valid INJECT_FAILUREs: the first MAX_LIVE_FAULTS are ACCEPTED, the rest DENIED
    (each live fault costs every step a look), and the run flies to its end."""
    results: list[str] = []

    def during(base: int) -> None:
        # one sender for them all (a bound socket answers one live peer at a time)
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{base + 12}", source_system=255, source_component=190)
        try:
            for i in range(SimNode.MAX_LIVE_FAULTS + 2):
                conn.mav.command_long_send(1, mm.SIM_COMPID, mm.mav.MAV_CMD_INJECT_FAILURE, 0,
                                           mm.mav.FAILURE_UNIT_SENSOR_BARO, mm.mav.FAILURE_TYPE_WRONG, 0,
                                           0.001 * (i + 1), 0, 0, 0)
                ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
                results.append("none" if ack is None else {mm.mav.MAV_RESULT_ACCEPTED: "ACCEPTED",
                                                            mm.mav.MAV_RESULT_DENIED: "DENIED"}.get(ack.result, "?"))
        finally:
            conn.close()

    run = fly(tmp_path, "", during=during, hold_at_s=1.0)
    assert run.code == 0
    assert results == ["ACCEPTED"] * SimNode.MAX_LIVE_FAULTS + ["DENIED"] * 2, results
    assert len(run.node.live_faults) == SimNode.MAX_LIVE_FAULTS


def test_live_inject_failure_over_zenoh(tmp_path):
    """The control link over Zenoh (keys ctl2sim / sim2ctl): INJECT_FAILURE (VIO, STUCK) is ACCEPTED and
    the depth rate received is frozen from the next step."""
    port = free_port()
    results: list[str] = []

    def during(base: int) -> None:
        results.append(inject_failure(f"zenoh:tcp/127.0.0.1:{port}", "depth-rate", "stuck", timeout_s=20))

    run = fly(tmp_path, "", during=during, hold_at_s=1.0, control=f"zenoh:tcp/127.0.0.1:{port}?listen=1")
    assert results == ["ACCEPTED"]
    rate = run.truth("depth_rate_m_s")
    got = {step_of(t): v["z"] for t, v in run.vehicle.of("VISION_SPEED_ESTIMATE")}
    assert all(got[k] == pytest.approx(rate[k], abs=1e-6) for k in range(9))
    assert all(got[k] == got[8] for k in range(9, len(rate)))
    assert abs(rate[-1] - rate[8]) > 1e-4  # the truth moved on


def test_live_clear_ends_a_live_fault(tmp_path):
    """BARO OFF, then BARO OK a moment later: HIL_SENSOR is withheld from the next step until the clear, sent after."""
    def during(base: int) -> None:
        link = f"udp:127.0.0.1:{base}"
        assert inject_failure(link, "depth", "off") == "ACCEPTED"

        def clear() -> None:
            time.sleep(0.8)  # a few withheld steps (each waits resend_s for a reply that cannot come)
            assert inject_failure(link, "depth", "ok") == "ACCEPTED"
        threading.Thread(target=clear, daemon=True).start()

    run = fly(tmp_path, "", during=during, hold_at_s=1.0, duration_s=4.0)
    n = len(run.truth("depth_m"))
    missing = sorted(set(range(n)) - {step_of(t) for t, _ in run.vehicle.of("HIL_SENSOR")})
    assert missing and missing[0] == 9 and missing == list(range(9, 9 + len(missing)))
    assert missing[-1] < n - 1
    assert run.node.late_steps == len(missing) and run.node.injections == 2


def test_inject_failure_without_a_sim_bridge_times_out_clearly():
    """No sim bridge on the control port: the client says so after its time-out instead of hanging."""
    with pytest.raises(CagetrackError, match="no COMMAND_ACK"):
        inject_failure(f"udp:127.0.0.1:{free_port(13)}", "depth", "off", timeout_s=0.6)


# --- the processes ----------------------------------------------------------------------------

def _app(*args: str, log: Path | None = None) -> subprocess.Popen:
    out = open(log, "w") if log is not None else subprocess.DEVNULL
    proc = subprocess.Popen([sys.executable, "-m", "cagetrack.app", *args], stdout=out, stderr=out,
                            stdin=subprocess.DEVNULL, text=True)
    if log is not None:
        out.close()
    return proc


@pytest.mark.timeout(300)
def test_sim_bridge_process_applies_a_scenario_fault_and_a_live_one_from_the_cli(tmp_path):
    """The sim-bridge process flies a scenario's bias fault, and `cagetrack inject-failure depth garbage`
    sent while it runs is ACCEPTED and applied from the next step (NaN depth received); the trace's truth
    stays finite."""
    scenario = scenario_file(tmp_path, '[[faults]]\nkind = "sensor_bias"\nat_s = 0.5\nfor_s = 0.25\nvalue = 1.0\n')
    base = free_port(13)
    veh = FakeVehicle(base + 10, hold_at_us=mm.us(1.0))
    trace_path = tmp_path / "trace.csv"
    sim = _app("sim-bridge", str(scenario), "--link", f"udp:127.0.0.1:{base}", "--trace", str(trace_path),
               log=tmp_path / "sim.log")
    try:
        assert veh.held.wait(120), (tmp_path / "sim.log").read_text()
        cli = subprocess.run([sys.executable, "-m", "cagetrack.app", "inject-failure", "depth", "garbage",
                              "--link", f"udp:127.0.0.1:{base}"], capture_output=True, text=True, timeout=120)
        veh.release.set()
        code = sim.wait(120)
    finally:
        veh.release.set()
        stop_processes([sim])
        veh.close()
    assert cli.returncode == 0 and "ACCEPTED" in cli.stdout, cli.stdout + cli.stderr
    assert code == 0, (tmp_path / "sim.log").read_text()[-3000:]
    tr = read_trace(trace_path)
    depth = np.asarray(tr["depth_m"], dtype=float)
    got = dict(veh.got.of("HIL_SENSOR"))
    for k in range(len(depth)):
        alt = got[mm.us(k * DT_S)]["pressure_alt"]
        if k >= 9:
            assert math.isnan(alt), k
        else:
            bias = 1.0 if k in (4, 5) else 0.0
            assert -alt == pytest.approx(float(np.float32(depth[k] + bias)), abs=1e-6), k
    assert np.all(np.isfinite(depth))
    assert np.all(np.isnan(np.asarray(tr["meas_depth_m"], dtype=float)[9:]))
    assert "live fault sensor_nan:depth_m" in (tmp_path / "sim.log").read_text()
    faults = list(tr["faults"])
    assert faults[4:6] == ["sensor_bias:depth_m"] * 2 and set(faults[9:]) == {"sensor_nan:depth_m"}


@pytest.mark.timeout(300)
def test_three_processes_fly_through_a_bias_step_and_a_dropout(tmp_path, systems):
    """Sim bridge, vehicle agent and ground station in lockstep: a +1 m depth bias for 5 s drives the real
    vehicle shallower (it believes it is deep), the trace's truth shows it while meas_depth_m carries the
    bias (a 1 m step is faster than FS_DRATE_MAX: the sensor failsafe surfaces it); a 2 s HIL_SENSOR dropout
    later costs at most its own 16 steps and the run completes."""
    from gcs.station.launch import start_system, transport_string

    path = scenario_file(tmp_path, '[[faults]]\nkind = "sensor_bias"\nat_s = 10.0\nfor_s = 5.0\nvalue = 1.0\n'
                         '[[faults]]\nkind = "sensor_dropout"\nat_s = 20.0\nfor_s = 2.0\n', duration_s=30.0)
    path.write_text(path.read_text().replace("initial_depth_m = 2.0", "initial_depth_m = 3.0"))
    system = start_system(transport_string("udp"), tmp_path / "run", str(path), agent_args=("--mode", "depth_hold"))
    systems.append(system)
    assert system.wait_sim(240.0) == 0, system.log_path("sim").read_text()[-3000:]
    tr = read_trace(system.trace_path)
    t = np.asarray(tr["t_s"], dtype=float)
    depth = np.asarray(tr["depth_m"], dtype=float)
    meas = np.asarray(tr["meas_depth_m"], dtype=float)
    bias = (t >= 10.0 - 1e-9) & (t < 15.0 - 1e-9)
    assert np.allclose(meas[bias], depth[bias] + 1.0, atol=1e-9)
    assert np.allclose(meas[t < 10.0 - 1e-9], depth[t < 10.0 - 1e-9], atol=1e-9)
    before = depth[(t > 9.0) & (t < 10.0)].mean()
    # the ascent a 1 m error drives in 5 s (0.25 m measured): shallower by well over any noise, and rising
    assert depth[bias][-1] < before - 0.15 and np.all(np.diff(depth[bias][-20:]) < 0), (before, depth[bias])
    drop = (t >= 20.0 - 1e-9) & (t < 22.0 - 1e-9)
    late = np.asarray(tr["late"], dtype=bool)
    # the vehicle answers a step without HIL_SENSOR too (its sensor failsafe's planes), so the dropout costs at
    # most its own 16 steps, never the others
    assert drop.sum() == 16 and not late[~drop].any()
    assert np.all(np.isnan(meas[drop])) and np.all(np.isfinite(depth))
    assert "failsafe: sensors not trusted" in system.log_path("agent").read_text()
