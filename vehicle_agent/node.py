"""The vehicle agent process: a thin MAVLink shell around :class:`VehicleCore`.

Boundary (all frames through :mod:`cagetrack.messages`):

- ``hil`` link (sim bridge or hardware driver): HIL_STATE_QUATERNION +
  VISION_SPEED_ESTIMATE + HIL_SENSOR in,
  HIL_ACTUATOR_CONTROLS out (time_usec echoed), HEARTBEAT.
- ``ground`` link (ground station): SET_POSITION_TARGET_LOCAL_NED, COMMAND_LONG or COMMAND_INT
  (MAV_CMD_DO_SET_MODE, MAV_CMD_MISSION_START, MAV_CMD_DO_SET_MISSION_CURRENT), SET_MODE, PARAM_*,
  MISSION_* (MISSION_SET_CURRENT too), FILE_TRANSFER_PROTOCOL in; HEARTBEAT,
  telemetry, STATUSTEXT, COMMAND_ACK, PARAM_VALUE, PARAM_ERROR, MISSION_*, FTP NAK out. Replies
  are addressed to the requesting system/component; a request for the active mode is ACCEPTED
  without re-entering it (as ArduSub); other commands are UNSUPPORTED (explained once per id).

Stepping: in *lockstep* the agent steps at time t only when it holds both the sensor step
stamped t and a cage setpoint stamped t (the setpoint path is in lockstep too); if no
setpoint for t arrives within ``setpoint_wait_s`` of wall time it steps without one (the
cage target then predicts through the gap and the core reports it stale). Over a scenario's slow
lossy cage link (``[link]`` latency and loss) the step's reading is the one the same seeded delay
line releases at t (:attr:`AgentNode.setpoint_path`), or none, as in process. In *real time*
it steps on every sensor step with whatever setpoints have arrived.

Failsafes (:mod:`vehicle_agent.failsafe`, the table in ``docs/safety.md``): the ground link's
heartbeats and the sensor link's steps are judged here on the wall clock, each ``periodic``
tick; the sensor values, the depth limit and the cage setpoints in the step
(:class:`vehicle_agent.step.StepRunner`). A sensor step that cannot be trusted (NaN, missing
HIL_SENSOR, out of range, a jump, frozen) is still answered, with the failsafe's planes. With
the sensor link silent in real time the agent sends the blind ascent's planes on its own tick,
stamped with its estimate of the vehicle's time.

Time: the sensor stamps pass :class:`vehicle_agent.clock.StampGuard` (a stamp from the future
or the far past is refused, reported once, and never moves the vehicle's time; a re-base needs
FS_TIME_REBASE_N stamps that agree).

Who may send what (the table in ``docs/protocol.md``): on the ground link only the ground station
(SYSID_MYGCS, and SYSID_MYGCS_COMP unless 0) is obeyed; on the HIL link only this system's sensor driver
(HIL_COMPID). Anyone else's frame is refused before its handler runs: a command gets COMMAND_ACK DENIED
(SET_MODE too), a mission frame MISSION_ACK DENIED, a parameter request PARAM_ERROR PERMISSION_DENIED, all
addressed to the sender; anything else nothing. Refusals are counted per link and kind and said at most once a
second per kind. A mission upload is bound to its uploader's system and component and to its mission_type.
A setpoint's ``time_boot_ms`` is read on the vehicle's timeline (unwrapped near the vehicle's time) and refused
beyond SP_AHEAD_S ahead of it, so that one frame cannot hold the cage target.

Bad and hostile frames cost little: the links drop frames that do not parse (counted per
link and kind) before they reach the loop; each link has its own bounded queue and the loop
takes the sensor link's frames first, so no flood on the ground link delays a control step;
every text the network can cause (refusals, bad-frame reports, texts said while handling a
ground frame) goes out at most once a second per kind, saying how many were suppressed; the
counts go to the ground in SYS_STATUS at 1 Hz (:func:`cagetrack.messages.sys_status_msg`).

Signing (:mod:`cagetrack.signing`, ``docs/security.md``): with a key (``--signing-key`` at start, kept
in ``--state-dir``, or set by the ground station's SETUP_SIGNING) every link signs what it sends, as
its own link id, and refuses frames that are unsigned, do not verify, are replays or MAVLink 1; the
key and the timestamps are kept in the state directory (saved every 10 s and at exit).

Garbage collection (:class:`cagetrack.node.IdleGc`): once a step's planes and telemetry are sent, in the
time before the next sensor step, never between a sensor step's arrival and its planes.

Dead peer: the agent exits on its own when the HIL link has been silent for
``peer_timeout_s`` after the first sensor step (or ``startup_timeout_s`` before it). A
lost ground link does not stop it: FS_GCS_ENABLE says what it does.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

from pymavlink import mavftp_op
from pymavlink.dialects.v20.common import MAVLink_message

from cagetrack import messages as mm
from cagetrack import signing as sg
from cagetrack.errors import CagetrackError, ModeChangeRefused, OutOfRangeError
from cagetrack.link import Inbox, Link
from cagetrack.mission import MissionItem
from cagetrack.modes import Mode
from cagetrack.node import Every, IdleGc, StopFlag, realtime_scheduling
from cagetrack.ratelimit import BadFrameMonitor, KindLimiter, more_since
from cagetrack.setpoint_link import SetpointDelay
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.clock import Stamp, StampGuard, unwrap_ms
from vehicle_agent.context import SensorSample
from vehicle_agent.core import StepResult, VehicleCore
from vehicle_agent.failsafe import GroundLinkRule, SensorLinkRule
from vehicle_agent.onboard_log import OnboardLog
from vehicle_agent.scenario_program import ScenarioProgram
from vehicle_agent.step import StepRunner

mav = mm.mav
log = logging.getLogger("agent")

FTP_UNKNOWN_COMMAND = 7  # MAVLink FTP NAK error codes (pymavlink.mavftp.FtpError; that module pulls in more)
FTP_FILE_NOT_FOUND = 10
#: Real time: a step whose attitude and speed came but whose HIL_SENSOR has not within this (wall) is taken
#: without a depth (the three frames of a step are sent together). Lockstep waits for the sim bridge's resend.
SENSOR_FRAME_WAIT_S = 0.2


def _item_number(value: float, what: str) -> int:
    """A mission item number from a float command parameter: whole, 0..65535 (MAVLink's uint16 seq)."""
    if not math.isfinite(value) or value != int(value) or not 0 <= value <= 0xFFFF:
        raise CagetrackError(f"{what} {value:g} is not a mission item number")
    return int(value)
class WrongTarget(CagetrackError):
    """A frame addressed to another system."""


#: Ground-link frames a stranger is answered with COMMAND_ACK DENIED (the command it names; SET_MODE: DO_SET_MODE,
#: as its acceptance is acknowledged), MISSION_ACK DENIED (its mission_type), PARAM_ERROR PERMISSION_DENIED.
DENY_COMMAND = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE")
DENY_MISSION = ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL", "MISSION_REQUEST_LIST",
                "MISSION_REQUEST", "MISSION_REQUEST_INT")
DENY_PARAM = ("PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST")


def from_sensor_driver(core: VehicleCore, sysid: int, msg: MAVLink_message) -> bool:
    """Whether ``msg`` comes from the vehicle ``sysid``'s sensor driver (component HIL_COMPID of ``core``)."""
    return (msg.get_srcSystem(), msg.get_srcComponent()) == (sysid, int(core.ctx.params["HIL_COMPID"]))


#: Link priority of the agent's inbox: sensor steps before anything from the ground.
LINK_PRIORITY = ("hil", "ground")


@dataclass
class _Upload:
    """State of a mission upload in progress (we are the receiver)."""

    count: int
    items: list[MissionItem]
    sysid: int
    compid: int
    next_seq: int = 0
    last_request: float = 0.0
    retries: int = 0


class AgentNode:
    """The vehicle agent's I/O loop.

    Parameters
    ----------
    links : dict of str to Link
        ``hil`` and ``ground``.
    inbox : Inbox
        Where those links deliver.
    core : VehicleCore
    lockstep : bool
    start_mode : Mode, optional
        Mode entered at the first sensor step (as a scenario's start).
    program : ScenarioProgram, optional
        The scenario's test programme: hold-depth targets (fixed, following the cage, or a
        schedule) set before each step, and the planes test signal added to the command.
        The planes sent to the actuator and reported in telemetry are that sum.
    onboard_log : OnboardLog, optional
        The vehicle's own log: every step's sensor readings and the planes sent.
    signing : SigningState, optional
        Signing on from the start (a provisioned key, or the state directory's).
    state_dir : Path, optional
        Where a key set up by SETUP_SIGNING and the signing timestamps are kept.
    """

    MISSION_TIMEOUT_S = 1.0
    MISSION_RETRIES = 5
    #: Unsupported command ids explained by STATUSTEXT once each (ids come from the network: bounded).
    MAX_EXPLAINED = 64
    #: Texts of one kind the network can cause back to back before the one-a-second limit holds.
    TEXT_BURST = 5
    #: Sensor steps waiting for their setpoint (lockstep has one; more is a sender gone wrong).
    MAX_PENDING = 64
    #: Seconds between the loop's timer checks (heartbeats, failsafes, reports) while frames keep coming.
    TICK_S = 0.005

    def __init__(self, links: dict[str, Link], inbox: Inbox, core: VehicleCore, lockstep: bool = True,
                 start_mode: Mode | None = None, sysid: int = mm.VEHICLE_SYSID,
                 setpoint_wait_s: float = 2.0, peer_timeout_s: float = 10.0,
                 startup_timeout_s: float = 60.0, telemetry_hz: float = 8.0,
                 program: ScenarioProgram | None = None, onboard_log: OnboardLog | None = None,
                 signing: sg.SigningState | None = None, state_dir: Path | None = None,
                 setpoint_path: SetpointDelay[int] | None = None) -> None:
        self.links = links
        self.state_dir = state_dir
        self.signing: sg.SigningState | None = None
        if signing is not None:
            self._sign_with(signing)
        self.onboard_log = onboard_log
        self.inbox = inbox
        self.core = core
        self.lockstep = lockstep
        self.runner = StepRunner(core, program, start_mode)
        self.sysid = sysid
        self.setpoint_wait_s = setpoint_wait_s
        self.peer_timeout_s = peer_timeout_s
        self.startup_timeout_s = startup_timeout_s
        self.telemetry_period_s = 1.0 / telemetry_hz
        self.hil = mm.HilAssembler()
        self.pending: dict[int, tuple[mm.HilSample, float]] = {}  # time_usec -> (sample, wall arrival)
        self.setpoints: dict[int, CageSetpoint] = {}  # time_boot_ms -> setpoint
        #: Lockstep over a scenario's slow lossy cage link ([link] latency, loss): the same seeded delay line the sim
        #: bridge's cage path runs, fed the step times, says which reading each step gets (the newest released, as in
        #: process) or none (lost, or still on its way), so the step waits for exactly that one. None: the reading
        #: stamped with the step's own time.
        self.setpoint_path = setpoint_path
        self._wanted: dict[int, int | None] = {}  # step time_usec -> stamp (ms) of its setpoint, or None
        self._last_wanted_ms = -1
        self.setpoint_source_ok = True
        self.last_t_us = -1
        self.last_reply: tuple[int, float] | None = None
        self.last_tel_s = -math.inf
        self.last_mission_item = -1
        self.steps = 0
        self.refused = 0
        self.upload: _Upload | None = None
        self._accepted_upload: tuple[int, int, int] | None = None  # (sysid, compid, last seq) of the last upload
        self.last_hil_wall: float | None = None
        self.last_ground_wall: float | None = None
        p = core.ctx.params
        self.clock = StampGuard(p["FS_TIME_JUMP_S"], int(p["FS_TIME_REBASE_N"]))
        self.ground_rule = GroundLinkRule()
        self.sensor_link = SensorLinkRule()
        self.last_sample: tuple[float, float] | None = None  # (vehicle t_s, wall) of the last accepted step
        self.bad_sensor_steps = 0  # taken, but not trusted as they came (NaN, missing values)
        self._waiting_since: dict[int, float] = {}  # stamp -> wall: attitude and speed in, HIL_SENSOR not yet
        self._next_blind_send = 0.0
        self.started_wall = time.monotonic()
        self._heartbeat = Every(1.0)
        self._text_id = 0
        self._said_unsupported: set[int] = set()  # command ids already explained once by STATUSTEXT
        self._requester = (0, 0)  # (srcSystem, srcComponent) of the ground frame being handled
        # texts the network can cause: one per kind per second, after a burst of a few (an operator's
        # quick succession of distinct refusals still reads whole)
        self.limiter = KindLimiter(1.0, burst=self.TEXT_BURST)
        self.bad_frames = BadFrameMonitor(links, inbox)
        self.refused_by_kind: dict[str, int] = {}  # kinds from limiter.key: bounded
        self.setpoints_early = 0  # setpoints before any sensor step (no vehicle time to judge them by): dropped
        links["hil"].peer_filter = self.from_hil  # a stranger's frames must not become the HIL link's peer
        self._handling: str | None = None  # type of the ground frame being handled (the kind of its texts)
        self._status = Every(1.0)
        self._poll_bad = Every(0.1)
        self._rate_base = (0, 0)  # (received, dropped) at the last SYS_STATUS
        self.gc = IdleGc()
        #: Wall seconds from the arrival of the datagram completing a sensor step to its planes sent (the agent's
        #: share of the setpoint-to-planes latency; bounded: the last hour of steps at 8 Hz)
        self.in_agent_s: deque[float] = deque(maxlen=28_800)
        self._planes_wall = 0.0

    # --- outputs ------------------------------------------------------------------------

    def say(self, text: str, severity: str = "info", kind: str | None = None) -> None:
        """STATUSTEXT to the ground station and a log line.

        Rate-limited (one per second per ``kind``, the suppressed count said in the next) when
        ``kind`` is given, or for a warning or error said while handling a ground frame (kind: its
        type): the network chooses how often those are said. Info texts (a mode entered, a
        mission accepted) follow commands the vehicle obeyed and always go out.
        """
        if kind is None and severity in ("warning", "error"):
            kind = self._handling
        if kind is not None:
            before = self.limiter.allow(kind, time.monotonic())
            if before is None:
                return
            text += more_since(before)
        (log.warning if severity in ("warning", "error", "critical") else log.info)("%s", text)
        self._text_id = self._text_id % 255 + 1
        self.links["ground"].send_all(mm.statustext_msgs(text, severity, self._text_id))

    def ack(self, command: int, result: int, text: str | None = None, severity: str = "warning") -> None:
        """COMMAND_ACK to the requester, with a STATUSTEXT saying why when there is a reason."""
        if text:
            self.say(text, severity)
        sysid, compid = self._requester
        self.links["ground"].send(mav.MAVLink_command_ack_message(command, result, 0, 0, sysid, compid))

    # --- who may send what ------------------------------------------------------------------

    def gcs_id(self) -> tuple[int, int]:
        """(SYSID_MYGCS, SYSID_MYGCS_COMP): the ground station obeyed (component 0: any of its components)."""
        p = self.core.ctx.params
        return int(p["SYSID_MYGCS"]), int(p["SYSID_MYGCS_COMP"])

    def from_gcs(self, msg: MAVLink_message) -> bool:
        """Whether ``msg`` comes from the configured ground station."""
        sysid, compid = self.gcs_id()
        return msg.get_srcSystem() == sysid and compid in (0, msg.get_srcComponent())

    def from_hil(self, msg: MAVLink_message) -> bool:
        """Whether ``msg`` comes from this vehicle's sensor driver (its system, component HIL_COMPID)."""
        return from_sensor_driver(self.core, self.sysid, msg)

    def _foreign(self, link: str, msg: MAVLink_message) -> None:
        """A frame from a sender not allowed on ``link``: refused, answered where the protocol asks, counted, said
        at most once a second per link and kind; its handler never runs."""
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self.refused += 1
        key = self.limiter.key(f"sender {link} {kind}")
        self.refused_by_kind[key] = self.refused_by_kind.get(key, 0) + 1
        target = getattr(msg, "target_system", 0)
        if link == "ground" and target in (0, self.sysid):  # (one for another vehicle is not ours to answer)
            ground = self.links["ground"]
            if kind in DENY_COMMAND:
                command = mav.MAV_CMD_DO_SET_MODE if kind == "SET_MODE" else msg.command
                ground.send(mav.MAVLink_command_ack_message(command, mav.MAV_RESULT_DENIED, 0, 0, *src))
            elif kind in DENY_MISSION:
                ground.send(mav.MAVLink_mission_ack_message(*src, mav.MAV_MISSION_DENIED,
                                                            getattr(msg, "mission_type", 0)))
            elif kind in DENY_PARAM:
                name = mm.param_id(msg).encode() if hasattr(msg, "param_id") else b""
                ground.send(mav.MAVLink_param_error_message(*src, name, getattr(msg, "param_index", -1),
                                                            mav.MAV_PARAM_ERROR_PERMISSION_DENIED))
        if link == "ground":
            sysid, compid = self.gcs_id()
            who = f"the ground station (SYSID_MYGCS {sysid}" + (f", SYSID_MYGCS_COMP {compid})" if compid else ")")
        else:
            who = f"the sensor driver (system {self.sysid}, HIL_COMPID {int(self.core.ctx.params['HIL_COMPID'])})"
        self.say(f"refused {kind} from system {src[0]} component {src[1]} on the {link} link: not {who}",
                 "warning", kind=key)

    # --- the loop -----------------------------------------------------------------------

    def run(self, stop: StopFlag) -> int:
        """Serve until stopped or the sim is dead; returns the exit code."""
        log.info("vehicle agent up (%s)", "lockstep" if self.lockstep else "real time")
        with self.gc:
            return self._serve(stop)

    def _serve(self, stop: StopFlag) -> int:
        busy_since: float | None = None  # when the loop last found frames queued after running the timers
        while not stop:
            r = self.inbox.get(0.05)
            if r is not None:
                steps = self.steps
                try:
                    self.handle(r.link, r.msg)
                except CagetrackError as exc:  # a bad frame is reported, never fatal
                    self._refused(r.msg, exc)
                finally:
                    self._handling = None
                if self.steps != steps:  # the planes are sent: until the next sensor step the loop is idle
                    self.in_agent_s.append(self._planes_wall - r.t_wall)
                    self.gc.idle()
            now = time.monotonic()
            # the timers once the frames read so far are handled (a step's three frames come together: its planes
            # go first), and at least every TICK_S while frames keep coming (a flood does not stop them)
            if r is not None and len(self.inbox):
                if busy_since is None:
                    busy_since = now
                if now - busy_since < self.TICK_S:
                    continue
            busy_since = None
            self.periodic()
            self.report()
            now = time.monotonic()
            if self.last_hil_wall is None and now - self.started_wall > self.startup_timeout_s:
                log.error("no sensor data for %.0f s since start: exiting", self.startup_timeout_s)
                return 3
            if self.last_hil_wall is not None and now - self.last_hil_wall > self.peer_timeout_s:
                log.error("sim bridge silent for %.1f s: exiting", self.peer_timeout_s)
                return 3
        log.info("stopping (%s) after %d steps", stop.reason, self.steps)
        if self.in_agent_s:
            q = sorted(self.in_agent_s)
            log.info("sensor step in -> planes out, in the agent (last %d steps): median %.3f ms, p99 %.3f ms, "
                     "max %.3f ms", len(q), 1e3 * q[len(q) // 2], 1e3 * q[min(len(q) - 1, int(0.99 * len(q)))],
                     1e3 * q[-1])
        log.info("frames dropped: %s", self.drop_summary())
        if self.signing is not None:
            self.signing.save()
        return 0

    # --- bad and refused frames: counted, said at most once a second per kind ---------------

    def _refused(self, msg: MAVLink_message, exc: CagetrackError) -> None:
        self.refused += 1
        kind = self.limiter.key("wrong_target" if isinstance(exc, WrongTarget) else f"refused {msg.get_type()}")
        self.refused_by_kind[kind] = self.refused_by_kind.get(kind, 0) + 1
        self.say(f"refused {msg.get_type()}: {exc}", "warning", kind=kind)

    def drop_summary(self) -> str:
        """Every drop count so far, per link and kind, and per refusal kind (a log line)."""
        parts = [f"{link}.{kind}={n}" for (link, kind), n in self.bad_frames.counts().items() if n]
        parts += [f"{kind}={n}" for kind, n in sorted(self.refused_by_kind.items())]
        return ", ".join(parts) or "none"

    def report(self, now: float | None = None) -> None:
        """Rate-limited lines for the links' bad frames; SYS_STATUS with the counts at 1 Hz."""
        now = time.monotonic() if now is None else now
        if not self._poll_bad.due(now):
            return
        lines = [line for _link, line in self.bad_frames.poll(now)]
        lines += [f"{kind}: {n} more since" for kind, n in self.limiter.due(now)]  # a burst over: its count
        for line in lines:  # each already limited to one a second per kind
            self.say(line[:150], "warning")
        if self._status.due(now):
            self.links["ground"].send(self.sys_status())

    def sys_status(self) -> MAVLink_message:
        """SYS_STATUS with the drop counts (see :func:`cagetrack.messages.sys_status_msg`)."""
        counts = self.bad_frames.counts()
        by_kind = {k: sum(n for (_, kk), n in counts.items() if kk == k)
                   for k in ("bad_crc", "bad_prefix", "truncated", "malformed", "unknown_id", "queue_full")}
        received = sum(lk.rx_frames + lk.bad_frames for lk in self.links.values())
        dropped = sum(counts.values()) + self.refused
        r0, d0 = self._rate_base
        self._rate_base = (received, dropped)
        rate = 100.0 * (dropped - d0) / (received - r0) if received > r0 else 0.0
        return mm.sys_status_msg(min(rate, 100.0), dropped, by_kind["bad_crc"],
                                 by_kind["bad_prefix"] + by_kind["truncated"] + by_kind["malformed"],
                                 by_kind["unknown_id"], self.refused)

    def periodic(self) -> None:
        """Heartbeats, lockstep setpoint timeout, mission upload retries, ground loss."""
        now = time.monotonic()
        if self.signing is not None:
            self.signing.tick(now)
        if self._heartbeat.due(now):
            hb = mm.heartbeat_vehicle(self.core.mode)
            self.links["ground"].send(hb)
            self.links["hil"].send(hb)
        if self.lockstep:
            self.try_step()
        if self.upload is not None and now - self.upload.last_request > self.MISSION_TIMEOUT_S:
            if self.upload.retries >= self.MISSION_RETRIES:
                self.say(f"mission upload timed out waiting for item {self.upload.next_seq}", "warning")
                self._mission_ack(mav.MAV_MISSION_OPERATION_CANCELLED, self.upload.sysid, self.upload.compid)
                self.upload = None
            else:
                self.upload.retries += 1
                self._request_item()
        self.failsafe_tick(now)

    # --- failsafes on the wall clock ------------------------------------------------------

    def _say_events(self) -> None:
        """Say the events the core has now (a failsafe or a command acting between steps), then drop them.

        A mode change among them is also told at once with a HEARTBEAT (as an operator's is).
        """
        events = self.core.ctx.events
        for ev in events:
            self.say(ev.text, ev.severity)
        if any(ev.kind == "mode" for ev in events):
            self.links["ground"].send(mm.heartbeat_vehicle(self.core.mode))
        events.clear()

    def vehicle_time_s(self, now: float) -> float:
        """Best estimate of the vehicle's time at wall ``now``: the last step's time plus the wall time since."""
        if self.last_sample is None:
            return 0.0
        t_s, wall = self.last_sample
        return t_s + (now - wall) if not self.lockstep else t_s

    def failsafe_tick(self, now: float) -> None:
        """Ground link and sensor link rules, steps whose HIL_SENSOR never came, the blind ascent's own sends."""
        p = self.core.ctx.params
        a = self.ground_rule.tick(now, p)
        if a is not None:
            self.runner.apply(a)
            self._say_events()
        # lockstep: the simulated world waits for the sim, so its silence costs the vehicle nothing
        # (the dead-peer exit still applies)
        if not self.lockstep and (a := self.sensor_link.tick(now, p)) is not None:
            t_est = self.vehicle_time_s(now)
            self.runner.sensors_lost(t_est, f"no sensor step for {p['FS_SENS_TIMEOUT']:g} s", "sensor_link")
            self._say_events()
            self._next_blind_send = now
        if self.sensor_link.fired and not self.lockstep and now >= self._next_blind_send:
            blind = self.core.ctx.blind
            self._next_blind_send = now + 0.125
            t_est = self.vehicle_time_s(now)
            planes = blind.planes_at(t_est) if blind is not None else 0.0
            self.links["hil"].send(mm.actuator_msg(mm.us(t_est), planes))
        if not self.lockstep:  # lockstep: the sim bridge resends a step whose frame was lost
            waiting = self.hil.waiting()
            self._waiting_since = {t: self._waiting_since.get(t, now) for t in waiting}
            overdue = [t for t, first in self._waiting_since.items() if now - first > SENSOR_FRAME_WAIT_S]
            if overdue:
                self._take_without_sensor(max(overdue) + 1)

    def _take_without_sensor(self, before_us: int) -> None:
        for raw in self.hil.without_sensor(before_us):
            self._waiting_since.pop(raw.time_usec, None)
            self.bad_sensor_steps += 1
            log.debug("sensor step t = %.3f s without HIL_SENSOR: taken without a depth", raw.t_s)
            self._offer(raw)

    def handle(self, link: str, msg: MAVLink_message) -> None:
        """Dispatch one frame."""
        kind = msg.get_type()
        if mm.is_bad(msg):  # the links drop and count these (Link.bad_by_kind); never queued
            return
        if link == "hil":
            if not self.from_hil(msg):  # (nor may it keep the dead-peer exit quiet)
                self._foreign(link, msg)
                return
            self.last_hil_wall = time.monotonic()
            if kind in mm.HIL_STEP_MESSAGES:
                self.on_hil(msg)
            return
        if not self.from_gcs(msg):
            # another vehicle's heartbeat on a shared network is nobody's business; a second ground station's, or
            # any frame asking something of this vehicle, is refused (a GCS heartbeat would keep the failsafe quiet)
            if not (kind == "HEARTBEAT" and msg.type != mav.MAV_TYPE_GCS):
                self._foreign(link, msg)
            return
        if kind == "HEARTBEAT":
            # a ground station's (MAV_TYPE_GCS): another vehicle's on a shared network must not keep the failsafe quiet
            if msg.type == mav.MAV_TYPE_GCS:
                self.last_ground_wall = time.monotonic()
                if (a := self.ground_rule.heartbeat(self.last_ground_wall)) is not None:
                    self.runner.apply(a)
                    self._say_events()
            return
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            raise WrongTarget(f"addressed to system {target}, this vehicle is {self.sysid}")
        handler = getattr(self, f"on_{kind.lower()}", None)
        if handler is None:
            log.debug("ignoring %s", kind)
            return
        self._requester = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind != "SET_POSITION_TARGET_LOCAL_NED":  # (that one steps in lockstep: the step's events are ours)
            self._handling = kind  # warnings said now are the network's doing: limited per kind (say)
        handler(msg)

    # --- hardware boundary and stepping ---------------------------------------------------

    def on_hil(self, msg: MAVLink_message) -> None:
        try:
            sample = self.hil.add(msg)
        except mm.SensorStepError as exc:
            # still a step: answered, with the failsafe's planes (the failsafe says why, once)
            log.debug("sensor step t = %.3f s not usable as it came: %s", exc.partial.t_s, exc)
            self.bad_sensor_steps += 1
            sample = exc.partial
        except ValueError as exc:
            log.warning("refused sensor step: %s", exc)
            self.refused += 1
            return
        # a newer step's HIL_SENSOR (the frame sent last), or any frame SENSOR_FRAME_WAIT_S newer: an older
        # step's HIL_SENSOR is not coming (a frame reordered by one on the link still is)
        stamp = mm.stamp_us(msg)
        self._take_without_sensor(stamp if msg.get_type() == "HIL_SENSOR" else stamp - mm.us(SENSOR_FRAME_WAIT_S))
        if sample is not None:
            self._offer(sample)

    def _offer(self, sample: mm.HilSample) -> None:
        """A sensor step through the stamp guard, then stepped (lockstep: once its setpoint is here)."""
        t_us = sample.time_usec
        verdict = self.clock.offer(t_us)
        if verdict is Stamp.REPEAT:
            # A resend of a step already taken: answer again with the same planes.
            if self.last_reply is not None and self.last_reply[0] == t_us:
                self.links["hil"].send(mm.actuator_msg(*self.last_reply))
            return
        if verdict is Stamp.LATE:
            return
        if verdict is Stamp.REFUSED:
            self.refused += 1
            if self.clock.first_of_episode:
                last = self.clock.last_us
                self.say(f"sensor step stamped t = {sample.t_s:.3f} s refused: beyond FS_TIME_JUMP_S of the "
                         f"vehicle's time {last / 1e6 if last is not None else 0.0:.3f} s (said once)", "warning")
            return
        now = time.monotonic()
        if verdict is Stamp.REBASED:
            self._rebase(sample)
        self.last_sample = (sample.t_s, now)
        self.ground_rule.sample(now)
        if (a := self.sensor_link.sample(now)) is not None:
            self.runner.apply(a)  # said with the step's events
        if len(self.pending) >= self.MAX_PENDING:  # stamps come from the network: memory stays bounded
            raise CagetrackError(f"sensor step t = {sample.t_s:.3f} s refused: {len(self.pending)} steps pending")
        self.pending[t_us] = (sample, now)
        if self.setpoint_path is not None and t_us % 1000 == 0:
            self.setpoint_path.offer(sample.t_s, t_us // 1000)
            due = self.setpoint_path.due(sample.t_s)
            self._wanted[t_us] = due[-1] if due else None
        if self.lockstep:
            self.try_step()
        else:
            for t in sorted(self.pending):
                self.step(self.pending.pop(t)[0], None)

    def _rebase(self, sample: mm.HilSample) -> None:
        """FS_TIME_REBASE_N stamps agreed on a new timeline: the vehicle's times move onto it."""
        ctx = self.core.ctx
        old = ctx.sample.t_s if ctx.sample is not None else sample.t_s
        delta = sample.t_s - 0.125 - old  # the new step comes one nominal step after the last
        self.core.rebase(delta)
        self.runner.monitor.reset_time()
        self.pending.clear()
        self.setpoints.clear()
        self.last_t_us = sample.time_usec - 1
        self.say(f"vehicle time re-based from t = {old:.3f} s to {sample.t_s:.3f} s: "
                 f"{int(ctx.params['FS_TIME_REBASE_N'])} sensor stamps agreed", "warning")

    def on_set_position_target_local_ned(self, msg: MAVLink_message) -> None:
        sp = mm.decode_setpoint(msg)
        self.core.ctx.check_depth(sp.depth_m, "cage setpoint depth")  # OutOfRangeError -> refused
        # the stamp on the vehicle's timeline (time_boot_ms wraps at 2^32 ms): refused from beyond SP_AHEAD_S ahead
        # of the vehicle's time or from before it began, so no one frame holds the target
        now_s = self.vehicle_time_s(time.monotonic())
        stamp_s = unwrap_ms(msg.time_boot_ms, now_s)
        ahead_s = stamp_s - now_s
        if self.last_sample is None and ahead_s > self.core.ctx.params["SP_AHEAD_S"]:
            self.setpoints_early += 1  # no sensor step yet (lockstep's t = 0 aside): nothing to judge it by
            log.debug("setpoint stamped t = %.3f s before any sensor step: dropped", stamp_s)
            return
        if ahead_s > self.core.ctx.params["SP_AHEAD_S"]:
            raise OutOfRangeError(f"cage setpoint stamped t = {stamp_s:.3f} s, {ahead_s:.3f} s ahead of the vehicle's "
                                  f"time (SP_AHEAD_S {self.core.ctx.params['SP_AHEAD_S']:g} s)")
        if stamp_s < 0:
            raise OutOfRangeError(f"cage setpoint stamped {-stamp_s:.3f} s before the vehicle's time began")
        cage_sp = CageSetpoint(sp.depth_m, sp.rate_m_s, stamp_s)
        if self.lockstep:
            if not self.setpoint_source_ok:
                self.setpoint_source_ok = True
                log.info("setpoints again (t = %.3f s): lockstep on the setpoint path", stamp_s)
            key = mm.ms(stamp_s)
            newer = key > self._last_wanted_ms if self.setpoint_path is not None else key * 1000 > self.last_t_us
            if newer:
                self.setpoints.pop(key, None)
                self.setpoints[key] = cage_sp
                while len(self.setpoints) > 256:  # the earliest arrived: far-future stamps must not evict real ones
                    del self.setpoints[next(iter(self.setpoints))]
            self.try_step()
        else:
            self.core.push_setpoint(cage_sp, now_s)

    def try_step(self) -> None:
        """Lockstep: take the oldest pending sensor step once its setpoint is here (or late).

        After one wait times out the setpoint source counts as lost and later steps do not
        wait for it, until a setpoint arrives again (a dead ground station must not slow
        the run to one step per ``setpoint_wait_s``).
        """
        while self.pending:
            t_us = min(self.pending)
            sample, arrived = self.pending[t_us]
            if self.setpoint_path is not None:
                want = self._wanted.get(t_us)
                sp = self.setpoints.pop(want, None) if want is not None else None
                if want is not None and sp is None and self.setpoint_source_ok \
                        and time.monotonic() - arrived < self.setpoint_wait_s:
                    return
                self._wanted.pop(t_us, None)
                if want is not None:
                    self._last_wanted_ms = want
                del self.pending[t_us]
                for old in [k for k in self.setpoints if want is not None and k <= want]:
                    del self.setpoints[old]
                self.step(sample, sp)
                continue
            sp = self.setpoints.pop(t_us // 1000, None) if t_us % 1000 == 0 else None
            if sp is None and self.setpoint_source_ok and time.monotonic() - arrived < self.setpoint_wait_s:
                return
            if sp is None and self.setpoint_source_ok:
                self.setpoint_source_ok = False
                log.warning("no setpoint stamped t = %.3f s after %.1f s: stepping without until "
                            "setpoints come again", sample.t_s, self.setpoint_wait_s)
            del self.pending[t_us]
            self.step(sample, sp)

    def step(self, s: mm.HilSample, sp: CageSetpoint | None) -> None:
        """One control step on a sensor sample (and its setpoint in lockstep); any values: the failsafes judge them."""
        stepped = self.runner.step(s, sp)
        sensed = self.core.ctx.sample  # as the controllers saw it (dead-reckoned where the sensors are untrusted)
        assert sensed is not None
        if stepped.start_refusal is not None:
            log.warning("start mode not yet possible (%s): retrying each step", stepped.start_refusal)
        res, planes = stepped.result, stepped.planes_rad
        t_us = s.time_usec
        self.steps += 1
        self.last_t_us = t_us
        self.last_reply = (t_us, planes)
        self.links["hil"].send(mm.actuator_msg(t_us, planes))
        self._planes_wall = time.time()  # (the clock of Received.t_wall)
        if self.onboard_log is not None:
            self.onboard_log.write(sensed, planes, res.mode, res.output.command_m)
        if self.setpoint_path is None:  # (with one, try_step drops what the step's reading made old)
            for t in [t for t in self.setpoints if t * 1000 <= t_us]:
                del self.setpoints[t]
        if s.t_s - self.last_tel_s >= self.telemetry_period_s - 1e-9:
            self.last_tel_s = s.t_s
            self.telemetry(sensed, res, planes)
        for ev in res.events:
            self.say(ev.text, ev.severity)

    def telemetry(self, s: SensorSample, res: StepResult, planes_rad: float) -> None:
        """The 8 Hz telemetry set, plus MISSION_CURRENT when the item changes.

        ``planes_rad`` is what was sent to the actuator (the command plus any test signal).
        """
        out = res.output
        internals = {k: getattr(out, k) for k in mm.NAMED_VALUES}
        latest = self.core.ctx.cage.latest
        target = None
        if out.command_m is not None:
            target = (out.command_m, latest.rate_m_s if latest is not None and res.mode is not Mode.DEPTH_HOLD
                      else 0.0)
        ground = self.links["ground"]
        ground.send_all(mm.telemetry_msgs(s.t_s, s.depth_m, s.pitch_rad, s.pitch_rate_rad_s,
                                          s.depth_rate_m_s, planes_rad, internals, target))
        mission = self.core.modes.mission
        idx = mission.index if self.core.mode is Mode.MISSION else -1
        if idx != self.last_mission_item and idx >= 0:
            ground.send(mav.MAVLink_mission_current_message(idx, len(mission._active), 0, 0))
        self.last_mission_item = idx

    # --- commands -----------------------------------------------------------------------

    def _set_mode(self, custom_mode: float, source: str) -> None:
        cmd = mav.MAV_CMD_DO_SET_MODE
        if not math.isfinite(custom_mode) or custom_mode != int(custom_mode):
            self.ack(cmd, mav.MAV_RESULT_DENIED, f"mode {custom_mode} refused: not a mode number")
            return
        try:
            new = self.core.set_mode(int(custom_mode), source)
        except (ModeChangeRefused, CagetrackError) as exc:
            self.core.ctx.events.clear()  # the refusal event: the ACK's STATUSTEXT carries it
            self.ack(cmd, mav.MAV_RESULT_DENIED, str(exc))
            return
        for ev in self.core.ctx.events:
            self.say(ev.text, ev.severity)
        self.core.ctx.events.clear()
        self.ack(cmd, mav.MAV_RESULT_ACCEPTED)
        self.links["ground"].send(mm.heartbeat_vehicle(new))

    def on_timesync(self, msg: MAVLink_message) -> None:
        """Answer a TIMESYNC request (tc1 = 0) as MAVLink's time-sync protocol asks: our clock, their ts1 back."""
        if msg.tc1 == 0:
            self.links["ground"].send(mav.MAVLink_timesync_message(time.time_ns(), msg.ts1))

    def _mission_current(self) -> None:
        """MISSION_CURRENT to everyone: the item being flown, or the one the next entry starts at."""
        mission = self.core.modes.mission
        flying = self.core.mode is Mode.MISSION
        seq = mission.index if flying else mission.next_start[0]
        total = len(mission._active) if flying else len(mission.current_plan(self.core.ctx))
        self.links["ground"].send(mav.MAVLink_mission_current_message(seq, total, 0, 0))
        self.last_mission_item = seq if flying else -1  # telemetry() repeats it only when it changes

    def _mission_start(self, first_item: float, last_item: float) -> None:
        """MAV_CMD_MISSION_START: fly the mission from param1 to param2 (0, -1 or NaN: to the plan's end).

        Entering MISSION if needed, restarting it if flown; ACCEPTED, or DENIED with the reason.
        """
        cmd = mav.MAV_CMD_MISSION_START
        try:
            first = 0 if math.isnan(first_item) else _item_number(first_item, "first item")
            last = None if math.isnan(last_item) or last_item in (0, -1) else _item_number(last_item, "last item")
            self.core.start_mission(first, last, f"{self._credit()} MISSION_START")
        except CagetrackError as exc:
            self.core.ctx.events.clear()  # the refusal event: the ACK's STATUSTEXT carries it
            self.ack(cmd, mav.MAV_RESULT_DENIED, f"MISSION_START refused: {exc}")
            return
        self._say_events()
        self.ack(cmd, mav.MAV_RESULT_ACCEPTED)
        self.links["ground"].send(mm.heartbeat_vehicle(self.core.mode))
        self._mission_current()

    def _set_mission_current(self, seq: float, command: int | None) -> None:
        """MISSION_SET_CURRENT / MAV_CMD_DO_SET_MISSION_CURRENT: the mission continues at ``seq`` (flying it) or
        its next entry starts there; MISSION_CURRENT on success, a STATUSTEXT (and FAILED) on refusal."""
        try:
            if command is None or seq != -1:  # the command's -1: "no change" (we keep no jump counters to reset)
                self.core.set_mission_current(_item_number(seq, "mission item"))
        except CagetrackError as exc:
            self.core.ctx.events.clear()
            text = f"current mission item refused: {exc}"
            if command is None:
                self.say(text, "warning")
            else:
                self.ack(command, mav.MAV_RESULT_FAILED, text)
            return
        self._say_events()
        if command is not None:
            self.ack(command, mav.MAV_RESULT_ACCEPTED)
        self._mission_current()

    def on_mission_set_current(self, msg: MAVLink_message) -> None:
        self._set_mission_current(msg.seq, None)

    def on_command_long(self, msg: MAVLink_message) -> None:
        if msg.command == mav.MAV_CMD_DO_SET_MODE:
            self._set_mode(msg.param2, f"{self._credit()} DO_SET_MODE")
            return
        if msg.command == mav.MAV_CMD_MISSION_START:
            self._mission_start(msg.param1, msg.param2)
            return
        if msg.command == mav.MAV_CMD_DO_SET_MISSION_CURRENT:
            self._set_mission_current(msg.param1, msg.command)
            return
        # Ground stations poll some commands (MAVProxy: GET_HOME_POSITION every 2 s): explain once, then only ACK.
        log.debug("command %d not supported", msg.command)
        text = None
        if msg.command not in self._said_unsupported:
            if len(self._said_unsupported) < self.MAX_EXPLAINED:  # ids come from the network: bounded
                self._said_unsupported.add(msg.command)
            text = f"command {msg.command} not supported"
        self.ack(msg.command, mav.MAV_RESULT_UNSUPPORTED, text)

    on_command_int = on_command_long  # (QGroundControl's form: the same command and params this vehicle reads)

    def _credit(self) -> str:
        """Who a text credits with an accepted command: the ground station, by the ids it really sent from."""
        return f"ground station {self._requester[0]}/{self._requester[1]}"

    def on_file_transfer_protocol(self, msg: MAVLink_message) -> None:
        """MAVLink FTP: no file system here; every request gets a NAK so the client falls back at once.

        Open and list requests are answered FileNotFound, anything else UnknownCommand (the FTP spec's codes;
        MAVProxy then fetches parameters over the PARAM protocol without waiting for its time-outs).
        """
        seq, session, opcode = struct.unpack_from("<HBB", bytes(msg.payload))
        lookups = (mavftp_op.OP_OpenFileRO, mavftp_op.OP_ListDirectory, mavftp_op.OP_CalcFileCRC32,
                   mavftp_op.OP_OpenFileWO, mavftp_op.OP_CreateFile)
        error = FTP_FILE_NOT_FOUND if opcode in lookups else FTP_UNKNOWN_COMMAND
        nak = mavftp_op.FTP_OP((seq + 1) % 0x10000, session, mavftp_op.OP_Nack, 1, opcode, 0, 0, bytearray([error]))
        payload = bytes(nak.pack()).ljust(251, b"\0")
        sysid, compid = self._requester
        self.links["ground"].send(mav.MAVLink_file_transfer_protocol_message(0, sysid, compid, payload))

    # --- signing ---------------------------------------------------------------------------

    def _sign_with(self, state: sg.SigningState) -> None:
        self.signing = state
        for name, link in self.links.items():
            link.enable_signing(state, sg.LINK_IDS[name])

    def on_setup_signing(self, msg: MAVLink_message) -> None:
        """SETUP_SIGNING from the ground link: the key every link signs and verifies with from now on.

        With signing on, this frame itself had to verify with the current key (the links check
        every frame), so only a key holder changes or removes the key. A key and timestamp of
        all zeros switches signing off. The key is never logged or said: only its key id.
        """
        sysid, compid = self._requester
        key = sg.key_from_setup(msg)
        if key is None:
            if self.signing is not None:
                self.signing.forget()
            for link in self.links.values():
                link.disable_signing()
            self.signing = None
            self.say(f"signing off (SETUP_SIGNING from system {sysid} component {compid})", "warning")
            return
        if self.signing is not None and self.signing.key == key:
            # the same key again (a station's resend): the streams' timestamps are kept (a new state would
            # forget them, and frames captured within the last minute could be replayed)
            self.signing.timestamp = max(self.signing.timestamp, int(msg.initial_timestamp))
            log.info("SETUP_SIGNING from system %d component %d: key %s already in use", sysid, compid,
                     sg.key_id(key))
            return
        stored = self.signing.current() if self.signing is not None else 0
        state = sg.SigningState(key, self.state_dir, max(stored, int(msg.initial_timestamp)))
        if self.signing is not None:
            for link in self.links.values():
                link.disable_signing()
        self._sign_with(state)
        kept = "kept in the state directory" if self.state_dir is not None else \
            "NOT kept: no --state-dir, lost at restart"
        try:
            state.save()
        except (OSError, sg.SigningError) as exc:
            kept = f"NOT kept: {exc}"
        self.say(f"signing on: key {sg.key_id(key)} from system {sysid} component {compid} ({kept})",
                 "info" if self.state_dir is not None else "warning")

    def on_set_mode(self, msg: MAVLink_message) -> None:
        self._set_mode(msg.custom_mode, f"{self._credit()} SET_MODE")

    # --- parameters -----------------------------------------------------------------------

    def _param_value(self, name: str) -> None:
        store = self.core.ctx.params
        names = list(store)
        self.links["ground"].send(mm.param_value_msg(name, store[name], names.index(name), len(names)))

    def on_param_request_list(self, msg: MAVLink_message) -> None:
        for name in self.core.ctx.params:
            self._param_value(name)

    def on_param_request_read(self, msg: MAVLink_message) -> None:
        names = list(self.core.ctx.params)
        name = mm.param_id(msg)
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                raise CagetrackError(f"parameter index {msg.param_index} out of range (0..{len(names) - 1})")
            name = names[msg.param_index]
        if name not in names:
            self._param_error(msg, name)
        self._param_value(name)

    def _param_error(self, msg: MAVLink_message, name: str) -> NoReturn:
        """PARAM_ERROR DOES_NOT_EXIST to the requester, then refuse (the STATUSTEXT gives the reason).

        PARAM_ERROR is in common.xml (id 345, work in progress); clients that do not know it drop it and see
        the STATUSTEXT, as ArduPilot gives; no PARAM_VALUE is sent for a name that does not exist.
        """
        sysid, compid = self._requester
        self.links["ground"].send(mav.MAVLink_param_error_message(
            sysid, compid, name.encode(), getattr(msg, "param_index", -1), mav.MAV_PARAM_ERROR_DOES_NOT_EXIST))
        raise CagetrackError(f"unknown parameter {name!r}")

    def on_param_set(self, msg: MAVLink_message) -> None:
        name = mm.param_id(msg)
        if name not in self.core.ctx.params:
            self._param_error(msg, name)
        try:
            self.core.set_param(name, mm.param_set_value(msg))
        except ValueError as exc:
            self.say(f"PARAM_SET {name} refused, kept {self.core.ctx.params[name]:g}: {exc}", "warning")
        else:
            # the operator's changes are logged; a station's flood of PARAM_SETs is not a log flood
            before = self.limiter.allow("param_set_log", time.monotonic())
            if before is not None:
                log.info("parameter %s = %g%s", name, self.core.ctx.params[name], more_since(before))
            if name in ("FS_TIME_JUMP_S", "FS_TIME_REBASE_N"):  # the stamp guard's rule (not re-read per tick)
                p = self.core.ctx.params
                self.clock.set_rule(p["FS_TIME_JUMP_S"], int(p["FS_TIME_REBASE_N"]))
        self._param_value(name)

    # --- missions ----------------------------------------------------------------------

    def _mission_ack(self, result: int, sysid: int, compid: int,
                     mission_type: int = mav.MAV_MISSION_TYPE_MISSION) -> None:
        self.links["ground"].send(mav.MAVLink_mission_ack_message(sysid, compid, result, mission_type))

    def _only_missions(self, msg: MAVLink_message) -> None:
        """Fence and rally plans are not kept here: such a frame is answered UNSUPPORTED in its own type, and
        touches neither the plan nor an upload in progress."""
        mission_type = getattr(msg, "mission_type", mav.MAV_MISSION_TYPE_MISSION)
        if mission_type != mav.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(mav.MAV_MISSION_UNSUPPORTED, *self._requester, mission_type)
            raise CagetrackError(f"{msg.get_type()} of mission_type {mission_type}: only missions (0) are kept")

    def _request_item(self) -> None:
        up = self.upload
        assert up is not None
        up.last_request = time.monotonic()
        self.links["ground"].send(mav.MAVLink_mission_request_int_message(
            up.sysid, up.compid, up.next_seq, mav.MAV_MISSION_TYPE_MISSION))

    def _not_another_uploader(self, sysid: int, compid: int) -> None:
        """While one station uploads, another's MISSION_COUNT or item is DENIED to it (as ArduPilot), the upload
        going on; the uploader itself may restart its upload with a new MISSION_COUNT."""
        up = self.upload
        if up is not None and (sysid, compid) != (up.sysid, up.compid):
            self._mission_ack(mav.MAV_MISSION_DENIED, sysid, compid)
            raise CagetrackError(f"system {sysid} component {compid}: a mission upload from system {up.sysid} "
                                 f"component {up.compid} is in progress")

    def on_mission_count(self, msg: MAVLink_message) -> None:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        self._only_missions(msg)
        self._not_another_uploader(sysid, compid)
        if not 0 < msg.count <= 64:
            self.say(f"mission of {msg.count} items refused (1..64)", "warning")
            result = mav.MAV_MISSION_NO_SPACE if msg.count else mav.MAV_MISSION_INVALID
            self._mission_ack(result, sysid, compid)
            return
        self.upload = _Upload(msg.count, [], sysid, compid)
        self._accepted_upload = None
        self._request_item()

    def on_mission_item_int(self, msg: MAVLink_message) -> None:
        self._only_missions(msg)  # (a FENCE item must not become a MISSION item: bound to the upload's type)
        up = self.upload
        if up is None:
            if self._accepted_upload == (*self._requester, msg.seq):
                # the last item again: our ACCEPTED was lost and the station resends (PX4 acknowledges it again)
                self._mission_ack(mav.MAV_MISSION_ACCEPTED, *self._requester)
                return
            # as ArduPilot: MAV_MISSION_ERROR ("not accepting mission items now") to the sender, and the reason
            self._mission_ack(mav.MAV_MISSION_ERROR, *self._requester)
            raise CagetrackError(f"{msg.get_type()} without an upload in progress")
        self._not_another_uploader(*self._requester)
        if msg.seq != up.next_seq:
            log.info("mission item %d out of sequence (want %d): re-requesting", msg.seq, up.next_seq)
            self._request_item()
            return
        try:
            kind, dur, depth = mm.mission_item_fields(msg)
            item = MissionItem(kind, dur, depth)
            if kind == "hold_depth":
                self.core.ctx.check_depth(depth, f"mission item {msg.seq} depth")
        except ValueError as exc:
            self.upload = None
            self.say(f"mission refused: item {msg.seq}: {exc}", "warning")
            unsupported = isinstance(exc, mm.UnsupportedMissionCommand)
            self._mission_ack(mav.MAV_MISSION_UNSUPPORTED if unsupported else mav.MAV_MISSION_INVALID,
                              up.sysid, up.compid)
            return
        up.items.append(item)
        up.next_seq += 1
        up.retries = 0
        if up.next_seq < up.count:
            self._request_item()
            return
        self.upload = None
        self._accepted_upload = (up.sysid, up.compid, up.count - 1)
        self.core.modes.mission.load(tuple(up.items))
        flying = self.core.mode is Mode.MISSION
        when = " (applies when MISSION is next entered or restarted by MISSION_START)" if flying else ""
        self.say(f"mission of {len(up.items)} items accepted{when}")
        self._mission_ack(mav.MAV_MISSION_ACCEPTED, up.sysid, up.compid)

    on_mission_item = on_mission_item_int  # the deprecated float form: the same fields this vehicle reads

    def on_mission_request_list(self, msg: MAVLink_message) -> None:
        self._only_missions(msg)
        plan = self.core.modes.mission.current_plan(self.core.ctx)
        self.links["ground"].send(mav.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), len(plan), mav.MAV_MISSION_TYPE_MISSION))

    def on_mission_request_int(self, msg: MAVLink_message) -> None:
        self._only_missions(msg)
        plan = self.core.modes.mission.current_plan(self.core.ctx)
        if not 0 <= msg.seq < len(plan):
            self._mission_ack(mav.MAV_MISSION_INVALID_SEQUENCE, *self._requester)  # ends the download, as the spec asks
            raise CagetrackError(f"mission item {msg.seq} does not exist (0..{len(plan) - 1})")
        it = plan[msg.seq]
        self.links["ground"].send(mm.mission_item_msg(msg.get_srcSystem(), msg.get_srcComponent(), msg.seq,
                                                      it.kind, it.duration_s, it.depth_m))

    on_mission_request = on_mission_request_int  # old clients; we answer with the INT form

    def on_mission_clear_all(self, msg: MAVLink_message) -> None:
        self._only_missions(msg)  # (a fence cleared must not clear the mission)
        self.core.modes.mission.load(None)
        self._accepted_upload = None
        self.say("mission cleared: MISSION flies the thesis mission from the parameters")
        self._mission_ack(mav.MAV_MISSION_ACCEPTED, msg.get_srcSystem(), msg.get_srcComponent())

    def on_mission_ack(self, msg: MAVLink_message) -> None:
        log.debug("mission ack %d from the ground", msg.type)


def serve(transport: str, scenario: str | None = None, lockstep: bool = True, sysid: int = mm.VEHICLE_SYSID,
          overrides: dict[str, str] | None = None, peer_timeout_s: float = 10.0,
          startup_timeout_s: float = 60.0, start_mode: str | None = None,
          log_path: Path | None = None, state_dir: Path | None = None, signing_key: Path | None = None) -> int:
    """Open the links and run the agent until stopped; the ``cagetrack agent`` command.

    ``log_path``: write the vehicle's own log there (:class:`OnboardLog`; must not exist).

    ``state_dir``: where the signing key and timestamps are kept (a key there turns signing on);
    ``signing_key``: a key file to sign with from the start (copied into ``state_dir``).

    ``scenario`` configures the core as the scenario does (design coefficients, parameters),
    enters its mode at the first sensor step and flies its test programme (hold-depth
    targets, planes test signal: :class:`ScenarioProgram`); ``start_mode`` overrides the mode.
    """
    from cagetrack.link import open_links
    from cagetrack.scenario import load_scenario
    from vehicle_agent.step import core_for

    stop = StopFlag()
    stop.install()
    mode: Mode | None = None
    program: ScenarioProgram | None = None
    sc = None
    if scenario is not None:
        sc = load_scenario(scenario)
        core = core_for(sc)
        mode = sc.mode
        program = ScenarioProgram(sc, core)
    else:
        core = VehicleCore()
    if start_mode is not None:
        mode = Mode.parse(start_mode)
    # before anything is made (a bad CAGETRACK_RT_PRIORITY leaves no key or log behind) and before the links
    # open: Zenoh's threads, started with the session, are scheduled as the loop is
    if not lockstep and (prio := realtime_scheduling()):
        log.info("real time: SCHED_FIFO priority %d", prio)
    signing = sg.load_or_provision(state_dir, signing_key)
    onboard = OnboardLog(log_path) if log_path is not None else None
    inbox = Inbox(LINK_PRIORITY)
    ids = (sysid, mm.VEHICLE_COMPID)
    try:
        links = open_links("agent", transport, inbox, {"hil": ids, "ground": ids}, sysid, overrides,
                           {"hil": lambda m: from_sensor_driver(core, sysid, m)})
    except BaseException:
        if onboard is not None:
            onboard.close()
        raise
    try:
        path: SetpointDelay[int] | None = None
        if lockstep and sc is not None and (sc.setpoint_latency_s > 0 or sc.setpoint_loss > 0):
            path = SetpointDelay(sc.setpoint_latency_s, sc.setpoint_loss, sc.link_seed)
        node = AgentNode(links, inbox, core, lockstep, mode, sysid, peer_timeout_s=peer_timeout_s,
                         startup_timeout_s=startup_timeout_s, program=program, onboard_log=onboard,
                         signing=signing, state_dir=state_dir, setpoint_path=path)
        if signing is not None:
            log.info("signing on: key %s, links signed as link ids %s", sg.key_id(signing.key),
                     ", ".join(f"{n} {sg.LINK_IDS[n]}" for n in links))
        return node.run(stop)
    finally:
        for link in links.values():
            link.close()
        if onboard is not None:
            onboard.close()
