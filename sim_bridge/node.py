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

Faults (``[[faults]]`` of the scenario, or MAV_CMD_INJECT_FAILURE on the ``control`` link;
``docs/fault-injection.md``): sensor faults and time jumps change what step 1 sends
(:class:`sim_bridge.faults.SensorFaults`), link faults act on the ``hil`` and ``cage`` links
in both directions (:class:`cagetrack.impair.Impairment`, on the sim time). A step with a
fault active waits at most ``resend_s`` for its reply (it may never come), in lockstep as in
real time: when the step's own reply is missing, the newest actuator command received since
the last one applied is applied (an actuator keeps its last command; a vehicle may send planes
unprompted), else the planes are held; either way the step counts late. The trace keeps the
truth; ``meas_*`` hold what was sent (NaN where NaN was sent or the frame withheld), before
the link faults.

The trace (:class:`cagetrack.trace.Trace`, one row per step, the planes applied during that
step; the vehicle's internals, :data:`cagetrack.trace.VEHICLE_COLUMNS`, unknown) goes to a
CSV file.
Signing (:mod:`cagetrack.signing`): with a key (``--signing-key``, kept in ``--state-dir``, or set
by SETUP_SIGNING on the control link) every link signs and verifies, each as its own link id.

Senders: on the ``hil`` link only the vehicle's frames (its system id, component ``vehicle_compid``,
MAV_COMP_ID_AUTOPILOT1) are taken; anyone else's are refused, counted per kind (:attr:`SimNode.foreign`) and
logged at most once a second (the same limiter as the refused replies).

Dead peer: in lockstep, when no reply comes for ``peer_timeout_s`` the run is aborted
(partial trace written, exit code 3).

Start in real time: the wall clock does not wait for a vehicle still starting, so before the first
step the sim bridge waits (at most ``vehicle_wait_s``) until it has heard the vehicle on the ``hil``
link (its heartbeat, sent there once a second: the path both ways works), sending its own heartbeats
meanwhile (over UDP the vehicle answers whoever spoke last). Unheard, it flies anyway (a vehicle that
never speaks is a test of its own: every step late). Lockstep needs no wait: the first step is resent.

Garbage collection (:class:`cagetrack.node.IdleGc`): in the idle time once the step's reply is in,
never in the middle of a step's frames.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from pymavlink.dialects.v20.common import MAVLink_message

from cagetrack import messages as mm
from cagetrack import signing as sg
from cagetrack.errors import CagetrackError
from cagetrack.faults import Fault, InjectRefused, decode_inject
from cagetrack.impair import Impairment
from cagetrack.link import Inbox, Link
from cagetrack.node import Every, IdleGc, StopFlag, realtime_scheduling
from cagetrack.ratelimit import BadFrameMonitor, KindLimiter, more_since
from cagetrack.scenario import Scenario
from cagetrack.setpoint_link import SetpointDelay
from cagetrack.trace import VEHICLE_COLUMNS, TraceBuilder
from cagetrack.vehicle import load_coefficients
from sim_bridge.faults import SensorFaults, StepPlan
from sim_bridge.plant import LinearPlant
from sim_bridge.sensors import SensorModel

mav = mm.mav
log = logging.getLogger("sim")


class SimNode:
    """The sim bridge's loop (see the module docstring).

    Parameters
    ----------
    links : dict of str to Link
        ``hil`` (to the vehicle) and ``cage`` (to the ground station); optionally ``control``
        (MAV_CMD_INJECT_FAILURE in, COMMAND_ACK out).
    scenario : Scenario
        Plant truth, initial depth, cage motion, sensor noise, duration.
    lockstep : bool
    vehicle_compid : int
        The vehicle's component id: its system's frames from any other component are refused on ``hil``.
    """

    #: An actuator reply stamped beyond the step flown plus this is refused (64 steps: room for a vehicle in
    #: failsafe stamping its unprompted planes with its own estimate of the time).
    REPLY_AHEAD_S = 8.0
    #: Live faults at once (INJECT_FAILURE); beyond, a new one is DENIED until some are cleared.
    MAX_LIVE_FAULTS = 32

    def __init__(self, links: dict[str, Link], inbox: Inbox, scenario: Scenario, lockstep: bool = True,
                 resend_s: float = 0.25, peer_timeout_s: float = 15.0, signing: sg.SigningState | None = None,
                 state_dir: Path | None = None, vehicle_compid: int = mm.VEHICLE_COMPID,
                 vehicle_wait_s: float = 5.0) -> None:
        self.links = links
        self.state_dir = state_dir
        self.signing: sg.SigningState | None = None
        if signing is not None:
            self._sign_with(signing)
        self.inbox = inbox
        self.sc = scenario
        self.lockstep = lockstep
        self.resend_s = resend_s
        self.peer_timeout_s = peer_timeout_s
        self.vehicle_wait_s = vehicle_wait_s
        self.vehicle_heard = False  # a frame from the vehicle on the hil link (real time's start waits for one)
        self.gc = IdleGc()
        # the planes actuator (and its lag, if the scenario has one) is the plant's
        self.plant = LinearPlant(load_coefficients(scenario.truth), scenario.dt_s, scenario.initial_depth_m,
                                 scenario.planes_lag_tau, scenario.heave_force_bias_N,
                                 scenario.pitch_moment_bias_Nm)
        self.sensors = SensorModel(scenario.noise, scenario.seed)
        self.trace = TraceBuilder(unknown=VEHICLE_COLUMNS)  # the vehicle's internals are the agent's
        self.late_steps = 0
        self.resends = 0
        self._heartbeat = Every(1.0)
        self.replies: dict[int, tuple[float, float, int]] = {}  # step time_usec -> (planes, wall arrival, seq)
        self.t_s = 0.0  # sim time of the step being flown: the link faults' clock
        self.sensor_faults = SensorFaults(scenario.faults, scenario.dt_s)
        self.impairments: dict[str, Impairment] = {}
        for i, name in enumerate(("hil", "cage")):
            if name in links:
                imp = Impairment([f for f in scenario.faults if f.is_link and f.link == name], lambda: self.t_s,
                                 scenario.seed + 101 * (i + 1))
                links[name].impair = imp
                self.impairments[name] = imp
        self.live_faults: list[Fault] = []
        self.injections = 0
        self._stamp_step: dict[int, int] = {}  # stamp sent (a time jump shifts it) -> the step's own stamp
        self._seq = 0  # replies received so far
        self._latest: tuple[int, float, int] | None = None  # newest reply: (step stamp, planes, seq)
        self._applied_seq = 0
        self._active_labels: tuple[str, ...] = ()
        self._last_command: tuple[tuple, int] | None = None  # (sender and params, result) of the last command
        # [link]: the cage readings' latency and loss, in sim time (cagetrack.setpoint_link)
        self.cage_path: SetpointDelay[MAVLink_message] = SetpointDelay(
            scenario.setpoint_latency_s, scenario.setpoint_loss, scenario.link_seed)
        self._cage_out: list[MAVLink_message] = []
        self.bad_frames = BadFrameMonitor(links, inbox)  # counted by the links, logged at most 1/s per kind
        self._poll_bad = Every(0.1)
        # refused actuator replies and injections: each of a misbehaving vehicle's few is logged (a burst of 20),
        # a flood is one line a second with the count
        self._refusals = KindLimiter(1.0, burst=20)
        self.vehicle_id = (links["hil"].tx.srcSystem, vehicle_compid)  # the sim bridge speaks with the vehicle's sysid
        self.foreign: dict[str, int] = {}  # hil frames refused for their sender, per type (bounded: the dialect)

    def _send_step(self, t_s: float, plan: StepPlan) -> float:
        self.links["hil"].send_all(plan.frames(t_s))
        sent = time.monotonic()
        for msg in self._cage_out:  # this step's cage readings, through the [link] latency and loss
            self.links["cage"].send(msg)
        return sent

    def _pump(self, timeout_s: float) -> None:
        """Take frames for up to ``timeout_s``; actuator replies are kept by time_usec."""
        r = self.inbox.get(timeout_s)
        while r is not None:
            m = r.msg
            kind = m.get_type()
            vehicle = (m.get_srcSystem(), m.get_srcComponent()) == self.vehicle_id
            if r.link == "hil" and not vehicle:
                self._foreign(m)
            elif r.link == "hil" and kind == "HIL_ACTUATOR_CONTROLS":
                try:
                    t_us, planes = mm.decode_actuator(m)
                    step_us = self._stamp_step.get(t_us, t_us)
                    if step_us > mm.us(self.t_s + self.REPLY_AHEAD_S):
                        # no step of the future was sent: kept, it would be the "newest command" for good
                        # (and a book the network could grow)
                        raise CagetrackError(f"stamped t = {step_us / 1e6:.3f} s, ahead of the step flown "
                                             f"(t = {self.t_s:.3f} s)")
                except ValueError as exc:
                    if (before := self._refusals.allow("actuator", time.monotonic())) is not None:
                        log.warning("refused actuator reply: %s%s", exc, more_since(before))
                else:
                    self._seq += 1
                    self.replies.setdefault(step_us, (planes, r.t_wall, self._seq))
                    if self._latest is None or step_us >= self._latest[0]:
                        self._latest = (step_us, planes, self._seq)
            elif r.link == "control" and kind == "COMMAND_LONG":
                self._command(r.link, m)
            elif r.link == "control" and kind == "SETUP_SIGNING":
                self._setup_signing(m)
            if r.link == "hil" and vehicle:
                self.vehicle_heard = True
            r = self.inbox.get(0.0)
        if self.signing is not None:
            self.signing.tick()
        for imp in self.impairments.values():
            imp.poll()
        now = time.monotonic()
        if self._poll_bad.due(now):  # (the counters, 10 looks a second: not once per frame)
            for _link, line in self.bad_frames.poll(now):
                log.warning("%s", line)
        if self._heartbeat.due(now):
            hb = mm.heartbeat_other(mav.MAV_TYPE_GENERIC)
            self.links["hil"].send(hb)
            self.links["cage"].send(hb)

    def _command(self, link: str, m) -> None:
        """MAV_CMD_INJECT_FAILURE: start (or clear) a live fault now; answered with COMMAND_ACK to the sender."""
        if m.target_system not in (0, self.links["hil"].tx.srcSystem) or m.target_component not in (0, mm.SIM_COMPID):
            return
        ident = (m.get_srcSystem(), m.get_srcComponent(), m.command,
                 *(repr(v) for v in (m.param1, m.param2, m.param3, m.param4)))  # repr: NaN equals NaN
        if m.confirmation > 0 and self._last_command is not None and self._last_command[0] == ident:
            result = self._last_command[1]  # a resend (our ACK was lost): answered again, applied once
        elif m.command != mav.MAV_CMD_INJECT_FAILURE:
            result = mav.MAV_RESULT_UNSUPPORTED
        else:
            result = mav.MAV_RESULT_ACCEPTED
            try:
                inj = decode_inject(int(m.param1), int(m.param2), int(m.param3), float(m.param4),
                                    self.t_s + self.sc.dt_s)  # from the next step: this one is sent
            except InjectRefused as exc:
                self._refuse_inject(exc)
                result = exc.result
            except (ValueError, OverflowError) as exc:  # a NaN unit or type
                self._refuse_inject(exc)
                result = mav.MAV_RESULT_DENIED
            else:
                if inj.fault is not None and len(self.live_faults) >= self.MAX_LIVE_FAULTS:
                    # every live fault is looked at every step: a flood of them would be CPU and memory
                    self._refuse_inject(ValueError(f"{len(self.live_faults)} live faults already: clear some"))
                    result = mav.MAV_RESULT_DENIED
                else:
                    self._inject(inj.fault, inj.clear_channel, inj.clear_link)
        self._last_command = (ident, result)
        self.links[link].send(mav.MAVLink_command_ack_message(m.command, result, 0, 0, m.get_srcSystem(),
                                                              m.get_srcComponent()))

    def _sign_with(self, state: sg.SigningState) -> None:
        self.signing = state
        for name, link in self.links.items():
            link.enable_signing(state, sg.LINK_IDS[name])

    def _setup_signing(self, m: MAVLink_message) -> None:
        """SETUP_SIGNING on the control link: sign and verify every link with that key (all zeros: off).

        With signing on, the frame itself had to verify with the current key. Only the key id is logged.
        """
        if m.target_system not in (0, self.links["hil"].tx.srcSystem) or m.target_component not in (0, mm.SIM_COMPID):
            return
        key = sg.key_from_setup(m)
        if key is not None and self.signing is not None and self.signing.key == key:
            return  # a resend of the key in use: its streams' timestamps kept
        for link in self.links.values():
            link.disable_signing()
        if key is None:
            if self.signing is not None:
                self.signing.forget()
            self.signing = None
            log.warning("signing off (SETUP_SIGNING from system %d)", m.get_srcSystem())
            return
        stored = self.signing.current() if self.signing is not None else 0
        self._sign_with(sg.SigningState(key, self.state_dir, max(stored, int(m.initial_timestamp))))
        assert self.signing is not None
        try:
            self.signing.save()
        except (OSError, sg.SigningError) as exc:
            log.warning("signing key not kept: %s", exc)
        log.info("signing on: key %s from system %d%s", sg.key_id(key), m.get_srcSystem(),
                 "" if self.state_dir is not None else " (no --state-dir: lost at restart)")

    def _foreign(self, m: MAVLink_message) -> None:
        """A frame on the HIL link from someone not the vehicle: refused (never applied), counted, logged 1/s."""
        kind = m.get_type()
        self.foreign[kind] = self.foreign.get(kind, 0) + 1
        if (before := self._refusals.allow(f"sender {kind}", time.monotonic())) is not None:
            log.warning("refused %s from system %d component %d on the hil link: not the vehicle (%d/%d)%s", kind,
                        m.get_srcSystem(), m.get_srcComponent(), *self.vehicle_id, more_since(before))

    def _refuse_inject(self, exc: Exception) -> None:
        if (before := self._refusals.allow("inject", time.monotonic())) is not None:
            log.warning("INJECT_FAILURE refused: %s%s", exc, more_since(before))

    def _inject(self, fault: Fault | None, clear_channel: str | None, clear_link: str | None) -> None:
        self.injections += 1
        if fault is None:
            ended = [f for f in self.live_faults if (f.is_link and f.link == clear_link)
                     or (f.is_sensor and f.channel == clear_channel)]
            self.live_faults = [f for f in self.live_faults if all(f is not e for e in ended)]
            self.sensor_faults.faults = [f for f in self.sensor_faults.faults if all(f is not e for e in ended)]
            for imp in self.impairments.values():
                imp.faults = [f for f in imp.faults if all(f is not e for e in ended)]
            log.info("t = %.3f s: live faults cleared: %s", self.t_s, ", ".join(f.label() for f in ended) or "none")
            return
        self.live_faults.append(fault)
        if fault.is_link:
            assert fault.link is not None
            self.impairments[fault.link].add(fault)
        else:
            self.sensor_faults.faults.append(fault)
        log.info("t = %.3f s: live fault %s (value %s)", self.t_s, fault.label(), fault.value)

    def _log_faults(self, plan: StepPlan) -> None:
        """One log line each time the set of active faults changes."""
        labels = tuple(f.label() for f in plan.active) + tuple(
            f.label() for imp in self.impairments.values() for f in imp.faults if f.active(self.t_s))
        if labels != self._active_labels:
            log.info("t = %.3f s: faults active: %s", self.t_s, ", ".join(labels) or "none")
            self._active_labels = labels

    def _faulted(self, plan: StepPlan) -> bool:
        """Whether a fault acts at this step (its reply may never come)."""
        return bool(plan.active) or any(f.active(self.t_s) for imp in self.impairments.values() for f in imp.faults)

    def wait_vehicle(self, stop: StopFlag) -> bool:
        """Real time's start: take frames (heartbeats sent meanwhile) until the vehicle is heard on ``hil``, at
        most ``vehicle_wait_s``; whether it was."""
        start = time.monotonic()
        end = start + self.vehicle_wait_s
        while not self.vehicle_heard and not stop and (now := time.monotonic()) < end:
            self._pump(min(0.02, end - now))
        if self.vehicle_heard:
            log.info("vehicle heard on the hil link after %.2f s: stepping", time.monotonic() - start)
        elif not stop:
            log.warning("no frame from the vehicle on the hil link in %.0f s: stepping without it", self.vehicle_wait_s)
        return self.vehicle_heard

    def run(self, stop: StopFlag) -> int:
        """Fly the scenario; returns 0 when complete, 3 on a dead vehicle, 130 when stopped."""
        sc = self.sc
        log.info("sim bridge: %s, %d steps, %s", sc.name, sc.steps,
                 "lockstep" if self.lockstep else "real time")
        if not self.lockstep:
            self.wait_vehicle(stop)
        with self.gc:
            return self._fly(stop)

    def _fly(self, stop: StopFlag) -> int:
        sc, plant = self.sc, self.plant
        planes = 0.0
        t0 = first_done = time.monotonic()
        for k in range(sc.steps):
            if stop:
                log.info("stopped (%s) at step %d", stop.reason, k)
                return 130
            t = k * sc.dt_s
            t_us = mm.us(t)
            self.t_s = t
            reading = self.sensors.read(plant)
            plan = self.sensor_faults.plan(t, reading)
            self._stamp_step[mm.us(max(0.0, t + plan.shift_s))] = t_us
            if k % 64 == 0:  # a minute is plenty (looked at every 8 s of steps: not the whole book each step)
                for old in [u for u in self._stamp_step if u < t_us - 60_000_000]:
                    del self._stamp_step[old]
            self._log_faults(plan)
            faulted = self._faulted(plan)
            cage_truth = sc.cage
            self.cage_path.offer(t, mm.cage_sensor_msg(t, cage_truth.depth_m(t), cage_truth.rate_m_s(t)))
            self._cage_out = self.cage_path.due(t)
            wall_sent = time.time()
            sent_wall = self._send_step(t, plan)
            late = False
            if self.lockstep:
                last_send = time.monotonic()
                while t_us not in self.replies:
                    if stop:
                        return 130
                    now = time.monotonic()
                    if faulted and now - sent_wall > self.resend_s:
                        break  # the reply may never come: hold the planes (below)
                    if now - sent_wall > self.peer_timeout_s:
                        log.error("no reply for step %d (t = %.3f s) in %.0f s: vehicle dead, aborting",
                                  k, t, self.peer_timeout_s)
                        return 3
                    if now - last_send > self.resend_s:
                        self._send_step(t, plan)
                        self.resends += 1
                        last_send = now
                    self._pump(0.02)
                self.gc.idle()
            else:
                deadline = t0 + (k + 1) * sc.dt_s
                collected = False
                while (now := time.monotonic()) < deadline and not stop:
                    self._pump(min(0.02, deadline - now))
                    if not collected and t_us in self.replies:  # the step's reply is in: the rest is idle
                        self.gc.idle()
                        collected = True
                if not collected:
                    self.gc.idle()
            if t_us in self.replies:
                planes, arrived, self._applied_seq = self.replies[t_us]
                latency = arrived - wall_sent
            else:
                late = True
                self.late_steps += 1
                latency = float("nan")
                if self._latest is not None and self._latest[2] > self._applied_seq:
                    # the newest command the actuator was sent since the last one applied
                    _, planes, self._applied_seq = self._latest
            for old in [u for u in self.replies if u <= t_us]:
                del self.replies[old]
            if k == 0:
                first_done = time.monotonic()  # the steady state's start: the vehicle has answered once
            cage = sc.cage.depth_m(t)
            x = plant.x
            meas = plan.sent
            self.trace.append(t_s=t, depth_m=plant.depth_m, cage_m=cage, planes_rad=planes,
                              error_m=plant.depth_m - cage, pitch_rad=float(x[2]), pitch_rate_rad_s=float(x[1]),
                              heave_m_s=float(x[0]), depth_rate_m_s=plant.depth_rate_m_s,
                              meas_depth_m=meas.depth_m, meas_pitch_rad=meas.pitch_rad,
                              meas_pitch_rate_rad_s=meas.pitch_rate_rad_s,
                              meas_depth_rate_m_s=meas.depth_rate_m_s, late=late, sp_to_planes_s=latency,
                              faults=" ".join(self._active_labels) or "none")
            plant.step(planes)
        end = time.monotonic()
        self.stepping_wall_s = end - t0
        log.info("scenario complete: %d steps, %d resends, %d late, stepping took %.3f s wall",
                 sc.steps, self.resends, self.late_steps, self.stepping_wall_s)
        if sc.steps > 1:  # (the link benchmark's figure: start-up and the first step's wait left out)
            log.info("the %d steps after the first took %.3f s wall", sc.steps - 1, end - first_done)
        if self.foreign:
            log.info("hil frames refused for their sender: %s", ", ".join(f"{k}={n}" for k, n in self.foreign.items()))
        return 0


def serve(transport: str, scenario: str, lockstep: bool = True, trace_path: Path | None = None,
          sysid: int = mm.VEHICLE_SYSID, overrides: dict[str, str] | None = None,
          peer_timeout_s: float = 15.0, state_dir: Path | None = None, signing_key: Path | None = None) -> int:
    """Open the links, fly the scenario, write the trace; the ``cagetrack sim-bridge`` command.

    ``state_dir``, ``signing_key``: signing, as the agent's (:func:`cagetrack.signing.load_or_provision`).
    """
    from cagetrack.link import open_links
    from cagetrack.scenario import load_scenario

    stop = StopFlag()
    stop.install()
    sc = load_scenario(scenario)
    # before anything is made (a bad CAGETRACK_RT_PRIORITY leaves no key behind) and before the links open:
    # Zenoh's threads, started with the session, are scheduled as the loop is
    if not lockstep and (prio := realtime_scheduling()):
        log.info("real time: SCHED_FIFO priority %d", prio)
    signing = sg.load_or_provision(state_dir, signing_key)
    inbox = Inbox(("hil", "cage"))  # the vehicle's replies first
    links = open_links("sim", transport, inbox,
                       {"hil": (sysid, mm.SIM_COMPID), "cage": (mm.CAGE_SYSID, mm.CAGE_COMPID)},
                       sysid, overrides)
    try:  # optional: without it the run flies, only live fault injection is off
        links.update(open_links("sim-control", transport, inbox, {"control": (sysid, mm.SIM_COMPID)}, sysid,
                                overrides))
    except CagetrackError as exc:
        log.warning("no control link, live fault injection off: %s", exc)
    node = SimNode(links, inbox, sc, lockstep, peer_timeout_s=peer_timeout_s, signing=signing, state_dir=state_dir)
    if signing is not None:
        log.info("signing on: key %s", sg.key_id(signing.key))
    try:
        return node.run(stop)
    finally:
        if node.signing is not None:
            node.signing.save()
        if trace_path is not None:
            Path(trace_path).parent.mkdir(parents=True, exist_ok=True)
            node.trace.build().write_csv(trace_path)
            log.info("trace written to %s (%d rows)", trace_path, len(node.trace))
        for link in links.values():
            link.close()
