"""The sim bridge process: plant, sensors and cage behind the HIL link and the cage sensor.

Each step k (t = k dt):

1. read the sensors and send HIL_STATE_QUATERNION + VISION_SPEED_ESTIMATE + HIL_SENSOR
   stamped t to the vehicle;
2. send the cage depth at t (LOCAL_POSITION_NED from the cage system) to the ground station,
   which relays it to the vehicle as the setpoint stamped t;
3. *lockstep*: wait for HIL_ACTUATOR_CONTROLS echoing t, resending 1 and 2 every
   ``resend_s`` (a lost datagram only delays the step; the vehicle answers resends of a
   step it already took with the same planes); *real time*: wait for the wall clock
   (t0 + (k+1) dt) and apply the newest reply for step k, else hold the previous planes
   and count the step late;
4. advance the plant one step with the planes held.

The trace (:class:`cagetrack.trace.Trace`, one row per step, the planes applied during that
step; the vehicle's internals, :data:`cagetrack.trace.VEHICLE_COLUMNS`, unknown) goes to a
CSV file.
Dead peer: in lockstep, when no reply comes for ``peer_timeout_s`` the run is aborted
(partial trace written, exit code 3).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from cagetrack import messages as mm
from cagetrack.link import Inbox, Link
from cagetrack.node import Every, StopFlag
from cagetrack.ratelimit import BadFrameMonitor
from cagetrack.scenario import Scenario
from cagetrack.trace import VEHICLE_COLUMNS, TraceBuilder
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant
from sim_bridge.sensors import SensorModel

mav = mm.mav
log = logging.getLogger("sim")


class SimNode:
    """The sim bridge's loop (see the module docstring).

    Parameters
    ----------
    links : dict of str to Link
        ``hil`` (to the vehicle) and ``cage`` (to the ground station).
    scenario : Scenario
        Plant truth, initial depth, cage motion, sensor noise, duration.
    lockstep : bool
    """

    def __init__(self, links: dict[str, Link], inbox: Inbox, scenario: Scenario, lockstep: bool = True,
                 resend_s: float = 0.25, peer_timeout_s: float = 15.0) -> None:
        self.links = links
        self.inbox = inbox
        self.sc = scenario
        self.lockstep = lockstep
        self.resend_s = resend_s
        self.peer_timeout_s = peer_timeout_s
        # the planes actuator (and its lag, if the scenario has one) is the plant's
        self.plant = LinearPlant(load_coefficients(scenario.truth), scenario.dt_s, scenario.initial_depth_m,
                                 scenario.planes_lag_tau)
        self.sensors = SensorModel(scenario.noise, scenario.seed)
        self.trace = TraceBuilder(unknown=VEHICLE_COLUMNS)  # the vehicle's internals are the agent's
        self.late_steps = 0
        self.resends = 0
        self._heartbeat = Every(1.0)
        self.replies: dict[int, tuple[float, float]] = {}  # time_usec -> (planes, wall arrival)
        self.bad_frames = BadFrameMonitor(links, inbox)  # counted by the links, logged at most 1/s per kind

    def _send_step(self, t_s: float, reading) -> float:
        self.links["hil"].send_all(mm.hil_sensor_msgs(t_s, reading.depth_m, reading.pitch_rad,
                                                      reading.pitch_rate_rad_s, reading.depth_rate_m_s))
        sent = time.monotonic()
        cage = self.sc.cage
        self.links["cage"].send(mm.cage_sensor_msg(t_s, cage.depth_m(t_s), cage.rate_m_s(t_s)))
        return sent

    def _pump(self, timeout_s: float) -> None:
        """Take frames for up to ``timeout_s``; actuator replies are kept by time_usec."""
        r = self.inbox.get(timeout_s)
        while r is not None:
            m = r.msg
            kind = m.get_type()
            if r.link == "hil" and kind == "HIL_ACTUATOR_CONTROLS":
                try:
                    t_us, planes = mm.decode_actuator(m)
                except ValueError as exc:
                    log.warning("refused actuator reply: %s", exc)
                else:
                    self.replies.setdefault(t_us, (planes, r.t_wall))
            elif mm.is_bad(m):
                log.warning("%s link: dropped bad frame: %s", r.link, getattr(m, "reason", kind))
            r = self.inbox.get(0.0)
        for _link, line in self.bad_frames.poll(time.monotonic()):
            log.warning("%s", line)
        if self._heartbeat.due():
            hb = mm.heartbeat_other(mav.MAV_TYPE_GENERIC)
            self.links["hil"].send(hb)
            self.links["cage"].send(hb)

    def run(self, stop: StopFlag) -> int:
        """Fly the scenario; returns 0 when complete, 3 on a dead vehicle, 130 when stopped."""
        sc, plant = self.sc, self.plant
        log.info("sim bridge: %s, %d steps, %s", sc.name, sc.steps,
                 "lockstep" if self.lockstep else "real time")
        planes = 0.0
        t0 = time.monotonic()
        for k in range(sc.steps):
            if stop:
                log.info("stopped (%s) at step %d", stop.reason, k)
                return 130
            t = k * sc.dt_s
            t_us = mm.us(t)
            reading = self.sensors.read(plant)
            wall_sent = time.time()
            sent_wall = self._send_step(t, reading)
            late = False
            if self.lockstep:
                last_send = time.monotonic()
                while t_us not in self.replies:
                    if stop:
                        return 130
                    now = time.monotonic()
                    if now - sent_wall > self.peer_timeout_s:
                        log.error("no reply for step %d (t = %.3f s) in %.0f s: vehicle dead, aborting",
                                  k, t, self.peer_timeout_s)
                        return 3
                    if now - last_send > self.resend_s:
                        self._send_step(t, reading)
                        self.resends += 1
                        last_send = now
                    self._pump(0.02)
            else:
                deadline = t0 + (k + 1) * sc.dt_s
                while (now := time.monotonic()) < deadline and not stop:
                    self._pump(min(0.02, deadline - now))
                if t_us not in self.replies:
                    late = True
                    self.late_steps += 1
            if t_us in self.replies:
                planes, arrived = self.replies[t_us]
                latency = arrived - wall_sent
            else:
                latency = float("nan")
            for old in [u for u in self.replies if u <= t_us]:
                del self.replies[old]
            cage = sc.cage.depth_m(t)
            x = plant.x
            self.trace.append(t_s=t, depth_m=plant.depth_m, cage_m=cage, planes_rad=planes,
                              error_m=plant.depth_m - cage, pitch_rad=float(x[2]), pitch_rate_rad_s=float(x[1]),
                              heave_m_s=float(x[0]), depth_rate_m_s=plant.depth_rate_m_s,
                              meas_depth_m=reading.depth_m, meas_pitch_rad=reading.pitch_rad,
                              meas_pitch_rate_rad_s=reading.pitch_rate_rad_s,
                              meas_depth_rate_m_s=reading.depth_rate_m_s, late=late, sp_to_planes_s=latency)
            plant.step(planes)
        self.stepping_wall_s = time.monotonic() - t0
        log.info("scenario complete: %d steps, %d resends, %d late, stepping took %.3f s wall",
                 sc.steps, self.resends, self.late_steps, self.stepping_wall_s)
        return 0


def serve(transport: str, scenario: str, lockstep: bool = True, trace_path: Path | None = None,
          sysid: int = mm.VEHICLE_SYSID, overrides: dict[str, str] | None = None,
          peer_timeout_s: float = 15.0) -> int:
    """Open the links, fly the scenario, write the trace; the ``cagetrack sim-bridge`` command."""
    from cagetrack.link import open_links
    from cagetrack.scenario import load_scenario

    stop = StopFlag()
    stop.install()
    sc = load_scenario(scenario)
    inbox = Inbox(("hil", "cage"))  # the vehicle's replies first
    links = open_links("sim", transport, inbox,
                       {"hil": (sysid, mm.SIM_COMPID), "cage": (mm.CAGE_SYSID, mm.CAGE_COMPID)},
                       sysid, overrides)
    node = SimNode(links, inbox, sc, lockstep, peer_timeout_s=peer_timeout_s)
    try:
        return node.run(stop)
    finally:
        if trace_path is not None:
            Path(trace_path).parent.mkdir(parents=True, exist_ok=True)
            node.trace.build().write_csv(trace_path)
            log.info("trace written to %s (%d rows)", trace_path, len(node.trace))
        for link in links.values():
            link.close()
