"""Decoded telemetry: what the ground station knows about each vehicle.

The ground station turns the MAVLink frames it receives (pymavlink message objects, decoded
by the links) into :class:`Reading` s, one per quantity, and keeps per-vehicle state for the
status table and link health. The dashboard, the status display and the run report all
read these, so the mapping from messages to quantities lives here once, following the
protocol's message mapping (``docs/protocol.md``, ``cagetrack.messages``):

===========================  ================================================
message (from)               readings
===========================  ================================================
HEARTBEAT (vehicle)          ``mode`` (custom_mode, :class:`cagetrack.modes.Mode`)
ATTITUDE                     ``pitch_rad``, ``pitch_rate_rad_s``
LOCAL_POSITION_NED (vehicle) ``depth_m`` (z, NED down), ``depth_rate_m_s`` (vz)
LOCAL_POSITION_NED (cage)    ``cage_m`` (the cage sensor, sysid 100)
SET_POSITION_TARGET_LOCAL_NED (sent by us)  ``setpoint_m`` (the relayed cage depth)
POSITION_TARGET_LOCAL_NED    ``target_m`` (what the vehicle tracks, predicted through gaps)
NAMED_VALUE_FLOAT            ``planes_rad`` (PLANES), ``error_m`` (ERR_M), ``command_m``
                             (CMD_M), controller internals (UCOMP, UFB, XCOM1, XCOM2, SIGMA)
STATUSTEXT                   ``event`` (text, with its severity; MAVLink 2 chunks joined by
                             :class:`cagetrack.messages.StatusTextAssembler`)
TIMESYNC (reply)             ``latency_ms`` (half the round trip)
PARAM_VALUE                  ``planes_limit_rad`` (PLANES_LIM_RAD); every value kept in
                             :attr:`VehicleState.params`
SYS_STATUS                   ``drop_rate_pct`` (drop_rate_comm / 100: the vehicle's share of
                             frames dropped, last second), ``errors_comm`` (frames dropped
                             since start: bad, refused, queue full; saturates at 65535)
===========================  ================================================

Time: every reading carries the vehicle's time (``time_boot_ms`` of the message, in s);
messages without a time field (HEARTBEAT, STATUSTEXT) take the latest time seen from that
vehicle, so events sit on the same timeline as the samples around them.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from cagetrack import messages as mm
from cagetrack.modes import Mode

#: System id of the ship's cage sensor.
CAGE_SYSID = mm.CAGE_SYSID
#: System id of the ground station itself.
GCS_SYSID = mm.GCS_SYSID
#: NAMED_VALUE_FLOAT name -> reading channel.
NAMED_CHANNELS = {
    "PLANES": "planes_rad",
    "ERR_M": "error_m",
    "CMD_M": "command_m",
    "UCOMP": "ucomp_rad",
    "UFB": "ufb_rad",
    "XCOM1": "xcom1",
    "XCOM2": "xcom2",
    "SIGMA": "sigma",
}
#: Channels that are numbers (the rest: ``mode`` is a Mode number too, ``event`` is text).
SCALAR_CHANNELS = ("depth_m", "depth_rate_m_s", "cage_m", "setpoint_m", "target_m", "command_m", "error_m",
                   "planes_rad", "pitch_rad", "pitch_rate_rad_s", "ucomp_rad", "ufb_rad", "xcom1", "xcom2",
                   "sigma", "loss_pct", "rate_hz", "latency_ms", "planes_limit_rad", "drop_rate_pct",
                   "errors_comm")
SEVERITY_NAMES = {0: "CRITICAL", 1: "CRITICAL", 2: "CRITICAL", 3: "ERROR", 4: "WARN", 5: "INFO", 6: "INFO",
                  7: "DEBUG"}


class Reading(NamedTuple):
    """One decoded quantity of one vehicle (a named tuple: built per frame, so as cheap as Python makes it).

    Attributes
    ----------
    sysid : int
        The vehicle (for the cage sensor: the vehicle the cage belongs to).
    t_s : float
        Vehicle time (s).
    channel : str
        What it is (see the module table), e.g. ``depth_m``.
    value : float or str
        SI value; the text for ``event``; the mode number for ``mode``.
    level : str
        For events: the rerun/text-log level (INFO, WARN, ERROR, CRITICAL, DEBUG).
    """

    sysid: int
    t_s: float
    channel: str
    value: float | str
    level: str = "INFO"


@dataclass
class SeqCounter:
    """Packet loss of one MAVLink source from the frame sequence numbers (as mavutil counts)."""

    received: int = 0
    lost: int = 0
    last_seq: int | None = None

    def add(self, seq: int) -> None:
        """Count a frame with sequence number ``seq`` (0..255)."""
        if self.last_seq is not None:
            gap = (seq - self.last_seq - 1) % 256
            # A huge "gap" is a restart of the sender or a reordered frame, not 255 lost frames.
            if gap < 128:
                self.lost += gap
        self.last_seq = seq
        self.received += 1

    @property
    def loss_pct(self) -> float:
        """Lost share of the frames sent so far (%)."""
        total = self.received + self.lost
        return 100.0 * self.lost / total if total else 0.0


@dataclass
class VehicleState:
    """What the ground station knows of one vehicle (latest values and link health)."""

    sysid: int
    t_s: float = 0.0
    mode: Mode | None = None
    latest: dict[str, float] = field(default_factory=dict)
    last_event: str = ""
    last_heard_wall: float = 0.0
    sources: dict[int, SeqCounter] = field(default_factory=dict)
    cage_frames: SeqCounter = field(default_factory=SeqCounter)
    latency_ms: float = math.nan
    params: dict[str, float] = field(default_factory=dict)
    texts: mm.StatusTextAssembler = field(default_factory=mm.StatusTextAssembler)
    arrivals: deque = field(default_factory=lambda: deque(maxlen=400))

    @property
    def loss_pct(self) -> float:
        """Lost share of the frames of every component of the vehicle (%)."""
        rec = sum(c.received for c in self.sources.values())
        lost = sum(c.lost for c in self.sources.values())
        return 100.0 * lost / (rec + lost) if rec + lost else 0.0

    @property
    def received(self) -> int:
        """Frames received from the vehicle."""
        return sum(c.received for c in self.sources.values())

    def rate_hz(self, now: float | None = None, window_s: float = 2.0) -> float:
        """Frames per second from this vehicle over the last ``window_s`` of wall time."""
        now = time.time() if now is None else now
        n = sum(1 for t in self.arrivals if now - t <= window_s)
        return n / window_s

    def age_s(self, now: float | None = None) -> float:
        """Wall time since anything was heard from the vehicle (inf if never)."""
        if not self.last_heard_wall:
            return math.inf
        return (time.time() if now is None else now) - self.last_heard_wall


class Fleet:
    """Per-vehicle decoding of every frame the ground station sees.

    Parameters
    ----------
    outgoing_sysid : int
        The ground station's own system id: frames from it are the ones it sent
        (setpoints), attributed to their ``target_system``.
    """

    def __init__(self, outgoing_sysid: int = GCS_SYSID) -> None:
        self.vehicles: dict[int, VehicleState] = {}
        self.gcs_sysid = outgoing_sysid

    def vehicle(self, sysid: int) -> VehicleState:
        """The state of vehicle ``sysid`` (created on first use)."""
        if sysid not in self.vehicles:
            self.vehicles[sysid] = VehicleState(sysid)
        return self.vehicles[sysid]

    def feed(self, msg: Any, t_wall: float | None = None, vehicle: int | None = None) -> list[Reading]:
        """Decode one message into readings.

        Parameters
        ----------
        msg : pymavlink MAVLink_message
        t_wall : float, optional
            Arrival time (s since the epoch); now if omitted.
        vehicle : int, optional
            The vehicle the frame belongs to when its source is not a vehicle (the cage
            sensor's frames arrive on a vehicle's cage link); else its srcSystem.
        """
        mtype = msg.get_type()
        if mtype in ("BAD_DATA", "UNKNOWN"):
            return []
        t_wall = time.time() if t_wall is None else t_wall
        src = msg.get_srcSystem()
        if src == self.gcs_sysid:
            return self._outgoing(msg, mtype)
        if src == CAGE_SYSID:
            if mtype != "LOCAL_POSITION_NED":
                return []
            if vehicle is None:
                # The cage sensor does not say whose cage it is: with one vehicle it is that
                # vehicle's; with several, only the link it came in on can tell (``vehicle``).
                if len(self.vehicles) != 1:
                    return []
                vehicle = next(iter(self.vehicles))
            sysid = vehicle
            v = self.vehicle(sysid)
            v.cage_frames.add(msg.get_seq())
            return self._set(v, [Reading(sysid, msg.time_boot_ms / 1e3, "cage_m", float(msg.z))])
        sysid = src if vehicle is None else vehicle
        v = self.vehicle(sysid)
        v.sources.setdefault(msg.get_srcComponent(), SeqCounter()).add(msg.get_seq())
        v.last_heard_wall = t_wall
        v.arrivals.append(t_wall)
        out: list[Reading] = []
        if hasattr(msg, "time_boot_ms") and mtype != "TIMESYNC":
            v.t_s = max(v.t_s, msg.time_boot_ms / 1e3)
        t = msg.time_boot_ms / 1e3 if hasattr(msg, "time_boot_ms") else v.t_s
        if mtype == "HEARTBEAT":
            if msg.autopilot != 8:  # MAV_AUTOPILOT_INVALID: a node that is not a vehicle
                try:
                    mode = Mode(int(msg.custom_mode))
                except ValueError:
                    mode = None
                if mode is not None:
                    if mode != v.mode:
                        out.append(Reading(sysid, t, "event", f"mode {mode.label}", "INFO"))
                    v.mode = mode
                    out.append(Reading(sysid, t, "mode", float(int(mode))))
            out.append(Reading(sysid, t, "loss_pct", v.loss_pct))
            out.append(Reading(sysid, t, "rate_hz", v.rate_hz(t_wall)))
        elif mtype == "ATTITUDE":
            out += [Reading(sysid, t, "pitch_rad", float(msg.pitch)),
                    Reading(sysid, t, "pitch_rate_rad_s", float(msg.pitchspeed))]
        elif mtype == "LOCAL_POSITION_NED":
            out += [Reading(sysid, t, "depth_m", float(msg.z)), Reading(sysid, t, "depth_rate_m_s", float(msg.vz))]
        elif mtype == "POSITION_TARGET_LOCAL_NED":
            out.append(Reading(sysid, t, "target_m", float(msg.z)))
        elif mtype == "NAMED_VALUE_FLOAT":
            ch = NAMED_CHANNELS.get(mm.text_of(msg))
            if ch is not None:
                out.append(Reading(sysid, t, ch, float(msg.value)))
        elif mtype == "STATUSTEXT":
            for st in v.texts.add(msg):  # a chunked text: one event when its last chunk is in
                v.last_event = st.text
                out.append(Reading(sysid, t, "event", st.text, SEVERITY_NAMES.get(st.severity, "INFO")))
        elif mtype == "PARAM_VALUE":
            name = mm.param_id(msg)
            v.params[name] = float(msg.param_value)
            if name == "PLANES_LIM_RAD":
                out.append(Reading(sysid, t, "planes_limit_rad", float(msg.param_value)))
        elif mtype == "SYS_STATUS":
            out += [Reading(sysid, t, "drop_rate_pct", msg.drop_rate_comm / 100.0),
                    Reading(sysid, t, "errors_comm", float(msg.errors_comm))]
        elif mtype == "TIMESYNC":
            if msg.tc1 != 0 and msg.ts1 > 0:
                rtt_ms = (time.time_ns() - int(msg.ts1)) / 1e6
                if 0 <= rtt_ms < 60_000:
                    v.latency_ms = rtt_ms / 2.0
                    out.append(Reading(sysid, v.t_s, "latency_ms", v.latency_ms))
        return self._set(v, out)

    def _outgoing(self, msg: Any, mtype: str) -> list[Reading]:
        if mtype != "SET_POSITION_TARGET_LOCAL_NED":
            return []
        v = self.vehicle(int(msg.target_system))
        return self._set(v, [Reading(v.sysid, msg.time_boot_ms / 1e3, "setpoint_m", float(msg.z))])

    @staticmethod
    def _set(v: VehicleState, readings: list[Reading]) -> list[Reading]:
        for r in readings:
            if r.channel != "event" and isinstance(r.value, float):
                v.latest[r.channel] = r.value
        return readings
