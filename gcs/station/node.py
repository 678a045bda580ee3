"""The ground station process: relays the cage depth, commands the vehicle, records.

- Cage relay (:class:`gcs.station.relay.CageRelay`): LOCAL_POSITION_NED from the cage system
  (the ship's cage sensor) becomes SET_POSITION_TARGET_LOCAL_NED to the vehicle, z and vz as
  measured and stamped with the time of the measurement (so the vehicle can tell a late
  setpoint from a fresh one).
- Recording: every frame in and out in a ``.tlog`` (8-byte big-endian microseconds, then
  the raw frame: what mavlogdump reads), and the vehicle's events (STATUSTEXT, acks, mode
  changes, mission/param results) as JSON lines on stdout and in an events file, each
  stamped with the vehicle time of the latest telemetry (``t_s``). Chunked STATUSTEXTs are
  joined by :class:`cagetrack.messages.StatusTextAssembler` (``"complete": false`` marks a
  text that lost chunks).
- Commands: lines on stdin (``mode NAME``, ``param-list``, ``param-get NAME``,
  ``param-set NAME VALUE``, ``upload FILE``, ``signing-setup``, ``quit``), answered as JSON lines;
  ``signing-setup`` sends SETUP_SIGNING with the station's own key (``--signing-key``).
- Mission upload (we are the sender, :class:`gcs.operator.mission_client.MissionUpload`):
  MISSION_COUNT, then each MISSION_ITEM_INT the vehicle requests, until MISSION_ACK; no
  request within ``MISSION_TIMEOUT_S`` resends the last frame, up to ``MISSION_RETRIES`` times.
  Mission files are QGC WPL 110 (:func:`cagetrack.mission.read_wpl`, pymavlink's mavwp).

Signing (``--signing-key``, :mod:`cagetrack.signing`): both links sign what they send (each as its own
link id) and refuse frames that do not verify; SETUP_SIGNING is never written to the ``.tlog`` nor
shown on the dashboard (its bytes are the key).

Senders: on the ground link only the vehicle's frames (its system, MAV_COMP_ID_AUTOPILOT1) are taken, and of
its replies (COMMAND_ACK, MISSION_*, PARAM_ERROR) only those addressed to this station (a refusal the vehicle
addresses to a stranger must not end this station's upload); on the cage link only the cage sensor's (100/1).
Others are refused, counted per link and kind (:attr:`GcsNode.foreign`), logged at most once a second per kind,
and never become a udpin link's peer.

Dead peer: the ground station exits on its own when the vehicle's heartbeat has been
missing for ``peer_timeout_s`` after it was first heard (exit code 3).
"""

from __future__ import annotations

import json
import logging
import queue
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError
from cagetrack.link import Inbox, Link
from cagetrack.mission import MissionItem, find_mission, read_wpl
from cagetrack.modes import Mode
from cagetrack.node import Every, IdleGc, StopFlag, normal_scheduling, realtime_scheduling
from cagetrack.ratelimit import BadFrameMonitor, KindLimiter, more_since
from gcs.operator import mission_client
from gcs.station.relay import CageRelay

mav = mm.mav
log = logging.getLogger("gcs")

#: Link priority of the ground station's inbox: the vehicle's frames before the cage readings it
#: relays. In lockstep the vehicle steps only when a relayed setpoint comes, so relaying after its
#: telemetry is taken keeps the telemetry queue one step long; relaying first let a lockstep run
#: outpace a busy station until the bounded queue dropped telemetry.
LINK_PRIORITY = ("ground", "cage")


def peer_filters(vehicle_sysid: int) -> dict[str, Callable[[Any], bool]]:
    """Who the ground station's udpin links may take as their peer: the vehicle (ground), the cage sensor (cage)."""
    def vehicle(m: Any) -> bool:
        return (m.get_srcSystem(), m.get_srcComponent()) == (vehicle_sysid, mm.VEHICLE_COMPID)

    def cage(m: Any) -> bool:
        return (m.get_srcSystem(), m.get_srcComponent()) == (mm.CAGE_SYSID, mm.CAGE_COMPID)

    return {"ground": vehicle, "cage": cage}


class GcsNode:
    """The ground station's loop (see the module docstring)."""

    MISSION_TIMEOUT_S = mission_client.TIMEOUT_S
    MISSION_RETRIES = mission_client.RETRIES
    #: Seconds between the loop's timer checks (heartbeats, commands, uploads) while frames keep coming.
    TICK_S = 0.005

    def __init__(self, links: dict[str, Link], inbox: Inbox, vehicle_sysid: int = mm.VEHICLE_SYSID,
                 out: TextIO | None = sys.stdout, events_path: Path | None = None,
                 peer_timeout_s: float = 10.0, commands: bool = False, recorder: Any = None) -> None:
        self.links = links
        self.inbox = inbox
        self.recorder = recorder  # gcs.recordings.recorder.Recorder: fleet state and dashboard (frames in and out)
        if recorder is not None:
            for lk in links.values():
                lk.on_send = recorder.frame
        self.vehicle = vehicle_sysid
        self.out = out
        self.events_fh = open(events_path, "w") if events_path else None
        self.peer_timeout_s = peer_timeout_s
        self.t_s = 0.0  # vehicle time of the latest telemetry
        self._t_s_wall = time.monotonic()  # when t_s was last set (here: the start)
        self.mode: Mode | int | None = None
        self.last_vehicle_wall: float | None = None
        self._limiter = KindLimiter(1.0, burst=5)  # refusals the network can cause: logged 1/s per kind
        self.foreign: dict[tuple[str, str], int] = {}  # ground link: (link, message type) -> refused for their sender
        self.relay = CageRelay(vehicle_sysid, lambda m: self.links["ground"].send(m),
                               lambda why: self._warn("cage", why))
        links["ground"].peer_filter = self.from_vehicle  # (udpin: a stranger's frames must not take the link)
        if "cage" in links:
            links["cage"].peer_filter = self.relay.from_cage
        self.telemetry_frames = 0
        self._texts = mm.StatusTextAssembler()
        self._heartbeat = Every(1.0)
        self.bad_frames = BadFrameMonitor(links, inbox)  # counted by the links, logged at most 1/s per kind
        self._poll_bad = Every(0.1)
        self.upload: mission_client.MissionUpload | None = None
        self.cmdq: queue.Queue[str] = queue.Queue()
        if commands:
            threading.Thread(target=self._stdin_reader, daemon=True).start()

    def from_vehicle(self, msg: Any) -> bool:
        """Whether ``msg`` comes from this station's vehicle (its autopilot component)."""
        return (msg.get_srcSystem(), msg.get_srcComponent()) == (self.vehicle, mm.VEHICLE_COMPID)

    def _warn(self, kind: str, text: str) -> None:
        if (before := self._limiter.allow(kind, time.monotonic())) is not None:
            log.warning("%s%s", text, more_since(before))

    @property
    def relayed(self) -> int:
        """Cage readings relayed to the vehicle so far."""
        return self.relay.relayed

    # --- output ---------------------------------------------------------------------------

    def emit(self, event: str, **kw: Any) -> None:
        """A JSON line on stdout and in the events file."""
        rec = {"event": event, "t_s": round(self.t_s, 6), "wall": round(time.time(), 6), **kw}
        line = json.dumps(rec)
        for fh in (self.out, self.events_fh):
            if fh is not None:
                fh.write(line + "\n")
                fh.flush()

    def _stdin_reader(self) -> None:
        for line in sys.stdin:
            self.cmdq.put(line.strip())
        self.cmdq.put("eof")

    # --- loop ----------------------------------------------------------------------------

    def run(self, stop: StopFlag) -> int:
        """Serve until stopped or the vehicle is dead; returns the exit code."""
        log.info("ground station up")
        next_tick = 0.0
        with IdleGc() as gc:  # collections when nothing is queued (a relayed setpoint never waits for one)
            try:
                while not stop:
                    r = self.inbox.get(0.05)
                    if r is not None:
                        self.handle(r.link, r.msg)
                        if not len(self.inbox):
                            gc.idle()
                        # the timers once the frames read so far are handled (a telemetry set comes in one
                        # datagram), and at least every TICK_S while frames keep coming
                        if len(self.inbox) and time.monotonic() < next_tick:
                            continue
                    next_tick = time.monotonic() + self.TICK_S
                    self.periodic(stop)
                    if self.last_vehicle_wall is not None and \
                            time.monotonic() - self.last_vehicle_wall > self.peer_timeout_s:
                        log.error("vehicle silent for %.1f s: exiting", self.peer_timeout_s)
                        return 3
                # Frames already received (an ACK that raced the quit) are still handled and reported.
                end = time.monotonic() + 0.2
                while time.monotonic() < end and (r := self.inbox.get(0.02)) is not None:
                    self.handle(r.link, r.msg)
                for st in self._texts.flush():  # a text whose last chunk never came is still reported
                    self._statustext(st)
                log.info("stopping (%s): %d setpoints relayed", stop.reason, self.relayed)
                return 0
            finally:
                if self.events_fh:
                    self.events_fh.close()

    def vehicle_clock_s(self) -> float:
        """The vehicle time of the latest telemetry, run on by the wall clock since it came (before
        any: the wall time since the station started): the clock of the ground link's faults."""
        return self.t_s + (time.monotonic() - self._t_s_wall)

    def periodic(self, stop: StopFlag) -> None:
        for lk in self.links.values():
            if lk.impair is not None:
                lk.impair.poll()
        now = time.monotonic()
        if self._poll_bad.due(now):  # (the counts, not each frame: 10 looks a second say as much)
            for _link, line in self.bad_frames.poll(now):
                log.warning("%s", line)
        if self._heartbeat.due(now):
            hb = mm.heartbeat_other(mav.MAV_TYPE_GCS)
            self.links["ground"].send(hb)
            self.links["cage"].send(hb)
            # link latency for the dashboard: the vehicle echoes ts1 (MAVLink time-sync protocol)
            self.links["ground"].send(mav.MAVLink_timesync_message(0, time.time_ns()))
        while not self.cmdq.empty():
            try:
                line = self.cmdq.get_nowait()
            except queue.Empty:
                break
            if line in ("quit", "eof"):
                if line == "quit":
                    stop.set("quit command")
                continue
            try:
                self.command(line)
            except (CagetrackError, ValueError) as exc:
                self.emit("command_error", command=line, error=str(exc))
        up = self.upload
        if up is not None:
            again = up.poll(time.monotonic())
            if again is not None:
                self.links["ground"].send(again)
                log.info("mission upload: no answer, resending (%d)", up.retries_used)
            elif up.finished:
                self.emit("mission_upload", result="timeout", items=len(up.items))
                self.upload = None

    def command(self, line: str) -> None:
        """One operator command (see the module docstring)."""
        words = line.split()
        if not words:
            return
        ground = self.links["ground"]
        op, args = words[0], words[1:]
        if op == "mode" and len(args) == 1:
            try:
                number = int(Mode.parse(args[0]))
            except CagetrackError:
                number = int(args[0]) if args[0].isdigit() else -1
                if number < 0:
                    raise
            ground.send(mav.MAVLink_command_long_message(
                self.vehicle, mm.VEHICLE_COMPID, mav.MAV_CMD_DO_SET_MODE, 0,
                mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number, 0, 0, 0, 0, 0))
        elif op == "set-mode" and len(args) == 1:  # the legacy SET_MODE message (MAVProxy, old tools)
            ground.send(mav.MAVLink_set_mode_message(self.vehicle, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                     int(Mode.parse(args[0]))))
        elif op == "param-list":
            ground.send(mav.MAVLink_param_request_list_message(self.vehicle, mm.VEHICLE_COMPID))
        elif op == "param-get" and len(args) == 1:
            ground.send(mav.MAVLink_param_request_read_message(self.vehicle, mm.VEHICLE_COMPID,
                                                              args[0].encode(), -1))
        elif op == "param-set" and len(args) == 2:
            ground.send(mav.MAVLink_param_set_message(self.vehicle, mm.VEHICLE_COMPID, args[0].encode(),
                                                      float(args[1]), mav.MAV_PARAM_TYPE_REAL32))
        elif op == "upload" and len(args) == 1:
            self.start_upload(read_wpl(find_mission(args[0])))
        elif op == "signing-setup" and not args:
            from cagetrack import signing as sg

            state = ground.signing
            if state is None:
                raise CagetrackError("signing-setup: this ground station has no key (start it with --signing-key)")
            ground.send(sg.setup_signing_msg(self.vehicle, mm.VEHICLE_COMPID, state.key))
            self.emit("signing_setup", key_id=sg.key_id(state.key))
        else:
            raise CagetrackError(f"unknown command {line!r}: mode NAME | set-mode NAME | param-list | "
                                 "param-get NAME | param-set NAME VALUE | upload FILE | signing-setup | quit")

    def start_upload(self, items: list[MissionItem]) -> None:
        """Begin a mission upload (one at a time: a new one replaces an upload in progress)."""
        self.upload = mission_client.MissionUpload(self.vehicle, items, mm.VEHICLE_COMPID, self.MISSION_TIMEOUT_S,
                                                   self.MISSION_RETRIES)
        self.links["ground"].send(self.upload.start(time.monotonic()))

    def _statustext(self, st: mm.StatusText) -> None:
        extra = {} if st.complete else {"complete": False}
        self.emit("statustext", severity=st.severity, text=st.text, **extra)

    def handle(self, link: str, msg: Any) -> None:
        """Dispatch one frame."""
        if self.recorder is not None:
            # the cage sensor does not say whose cage it is: it is this ground station's vehicle's
            self.recorder.frame(msg, vehicle=self.vehicle if link == "cage" else None)
        kind = msg.get_type()
        if mm.is_bad(msg):
            log.warning("%s link: dropped bad frame: %s", link, getattr(msg, "reason", kind))
            return
        if link == "cage":
            self.relay.feed(msg)  # (a stranger's frame refused there: counted in relay.foreign)
            return
        if not self.from_vehicle(msg):
            self.foreign[link, kind] = self.foreign.get((link, kind), 0) + 1
            self._warn(f"sender {link} {kind}", f"{link} link: refused {kind} from system {msg.get_srcSystem()} "
                                                f"component {msg.get_srcComponent()}: not vehicle {self.vehicle}")
            return
        if getattr(msg, "target_system", 0) not in (0, mm.GCS_SYSID) or \
                getattr(msg, "target_component", 0) not in (0, mm.GCS_COMPID):
            return  # the vehicle's answer to someone else (e.g. a stranger's command DENIED)
        if kind == "HEARTBEAT":
            self.last_vehicle_wall = time.monotonic()
            if msg.type == mav.MAV_TYPE_SUBMARINE and msg.custom_mode != self.mode:
                try:
                    self.mode = Mode(msg.custom_mode)
                    name = self.mode.label
                except ValueError:
                    self.mode, name = msg.custom_mode, str(msg.custom_mode)
                from pymavlink import mavutil

                self.emit("mode", mode=name, custom_mode=msg.custom_mode,
                          ardusub=mavutil.mode_string_v10(msg))
        elif kind == "ATTITUDE":
            self.t_s = msg.time_boot_ms / 1e3
            self._t_s_wall = time.monotonic()
            self.telemetry_frames += 1
        elif kind == "STATUSTEXT":
            for st in self._texts.add(msg):
                self._statustext(st)
        elif kind == "COMMAND_ACK":
            self.emit("ack", command=int(msg.command), result=int(msg.result),
                      accepted=msg.result == mav.MAV_RESULT_ACCEPTED)
        elif kind == "PARAM_VALUE":
            self.emit("param", name=mm.param_id(msg), value=float(msg.param_value),
                      index=int(msg.param_index), count=int(msg.param_count))
        elif kind in (*mission_client.REQUESTS, "MISSION_ACK") and self.upload is not None:
            up = self.upload
            answer = up.feed(msg, time.monotonic())
            if answer is not None:
                self.links["ground"].send(answer)
            if up.finished:
                self.emit("mission_upload", result="accepted" if up.accepted else f"refused ({up.result})",
                          items=len(up.items))
                self.upload = None
        elif kind == "MISSION_CURRENT":
            self.emit("mission_current", seq=int(msg.seq))


def serve(transport: str, sysid: int = mm.VEHICLE_SYSID, overrides: dict[str, str] | None = None,
          tlog: Path | None = None, events: Path | None = None, commands: bool = True,
          peer_timeout_s: float = 10.0, dashboard: str | None = None, rrd: Path | None = None,
          grpc_port: int = 9876, web_port: int = 9090, faults: str | None = None,
          signing_key: Path | None = None) -> int:
    """Open the links and run the ground station; the ``cagetrack gcs run`` command.

    ``tlog``: every frame in and out (:class:`gcs.recordings.tlog.TlogWriter`: flushed every 0.5 s; an
    existing file is never overwritten, a restart writes ``<stem>-N.tlog``). ``dashboard``
    (record | serve | spawn): the Rerun dashboard, recorded to ``rrd`` (default: beside the
    ``.tlog``). ``faults``: a scenario whose ``link = "ground"`` faults this end applies to the
    ground link (both directions), on :meth:`GcsNode.vehicle_clock_s`. ``signing_key``: sign and verify
    every frame with that key file's key (:mod:`cagetrack.signing`).
    """
    from cagetrack import signing as sg
    from cagetrack.link import open_links
    from gcs.recordings.recorder import Recorder
    from gcs.recordings.tlog import TlogWriter, new_tlog_path, numbered

    stop = StopFlag()
    stop.install()
    signing = sg.SigningState(sg.read_key_file(signing_key)) if signing_key is not None else None
    inbox = Inbox(LINK_PRIORITY)
    ids = (mm.GCS_SYSID, mm.GCS_COMPID)
    # CAGETRACK_RT_PRIORITY set (a real-time system's start): Zenoh's threads, started with the session, route
    # the sim bridge <-> vehicle samples and run at that priority; this loop and the recorder's threads do not
    prio = realtime_scheduling(default=None)
    try:
        links = open_links("gcs", transport, inbox, {"ground": ids, "cage": ids}, sysid, overrides,
                           peer_filters(sysid))
    finally:
        if prio:
            normal_scheduling()
            log.info("zenoh's threads (if any) at SCHED_FIFO priority %d, the loop normally scheduled", prio)
    if signing is not None:
        for name, link in links.items():
            link.enable_signing(signing, sg.LINK_IDS[name])
        log.info("signing on: key %s", sg.key_id(signing.key))
    writer = None
    recorder = None
    try:
        if tlog is not None:
            writer = TlogWriter(Path(tlog), if_exists="number")
            if writer.path != Path(tlog):
                log.warning("%s exists: recording to %s instead (nothing is overwritten)", tlog, writer.path)
            for link in links.values():
                link.tlog = writer
        if dashboard is not None:
            if rrd is None:
                rrd = writer.path.with_suffix(".rrd") if writer else new_tlog_path(Path("runs"), "gcs", ".rrd")
            recorder = Recorder(view=dashboard, log_frames=False, rrd_path=numbered(Path(rrd)),
                                grpc_port=grpc_port, web_port=web_port)
            if recorder.dashboard is not None and recorder.dashboard.web_url:
                log.info("dashboard in the browser: %s", recorder.dashboard.web_url)
        node = GcsNode(links, inbox, sysid, events_path=events, peer_timeout_s=peer_timeout_s,
                       commands=commands, recorder=recorder)
        if faults is not None:
            from cagetrack.impair import Impairment
            from cagetrack.scenario import load_scenario

            sc = load_scenario(faults)
            ground = [f for f in sc.faults if f.is_link and f.link == "ground"]
            links["ground"].impair = Impairment(ground, node.vehicle_clock_s, sc.seed + 303)
            log.info("ground link faults: %s", ", ".join(f"{f.label()} at {f.at_s:g} s" for f in ground) or "none")
        if writer is not None:
            node.emit("recording", tlog=str(writer.path), rrd=str(recorder.rrd_path) if recorder else None)
        return node.run(stop)
    finally:
        for link in links.values():
            link.tlog = None
            link.on_send = None
            link.close()
        if writer is not None:
            writer.close()
        if recorder is not None:
            recorder.close()
