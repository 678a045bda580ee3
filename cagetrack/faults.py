"""The fault set: sensor and link faults a scenario declares (``[[faults]]``) or MAV_CMD_INJECT_FAILURE starts.

Pure data and schedule, no I/O: the sim bridge applies the sensor faults to what it sends
and the link faults through :class:`cagetrack.impair.Impairment` on the links it owns; the
ground station applies the ``ground`` link faults (``cagetrack gcs run --faults``).
``docs/fault-injection.md`` says what each fault does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

#: Sensor faults: what the vehicle is sent for one channel (or frame).
SENSOR_KINDS = ("sensor_frozen", "sensor_nan", "sensor_stuck", "sensor_bias", "sensor_dropout")
#: Link faults: what happens to every datagram on one link, both directions, at the end that applies it.
LINK_KINDS = ("link_cut", "link_latency", "link_loss", "link_duplicate", "link_reorder")
FAULT_KINDS = (*SENSOR_KINDS, "time_jump", *LINK_KINDS)
#: The measured channels (sim_bridge.sensors.SensorReading's fields).
CHANNELS = ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s")
#: The HIL frame that carries each channel (cagetrack.messages.hil_sensor_msgs); sensor_dropout withholds it.
CHANNEL_FRAME = {"depth_m": "HIL_SENSOR", "pitch_rate_rad_s": "HIL_SENSOR", "pitch_rad": "HIL_STATE_QUATERNION",
                 "depth_rate_m_s": "VISION_SPEED_ESTIMATE"}
#: Links a fault can act on: hil and cage at the sim bridge, ground at the ground station.
FAULT_LINKS = ("hil", "cage", "ground")
#: Kinds whose ``value`` is required (the others take none).
NEEDS_VALUE = ("sensor_stuck", "sensor_bias", "time_jump", "link_latency", "link_loss")
#: The longest link latency a fault may declare (s): the held datagrams are memory, rate x latency.
MAX_LATENCY_S = 60.0
#: A reorder holds a datagram for the next one, at most this long (schedule clock, s) when none comes.
REORDER_HOLD_S = 0.5


@dataclass(frozen=True)
class Fault:
    """One fault, active on ``at_s <= t < at_s + for_s`` (``for_s`` None: to the end of the run).

    ``value`` (SI units): stuck-at value, bias step, time jump (s), latency (s) or loss share.
    ``time_jump`` without ``for_s`` shifts the one step at ``at_s``.
    """

    kind: str
    at_s: float = 0.0
    for_s: float | None = None
    channel: str = "depth_m"
    value: float | None = None
    link: str | None = None

    @property
    def is_sensor(self) -> bool:
        return self.kind in SENSOR_KINDS

    @property
    def is_link(self) -> bool:
        return self.kind in LINK_KINDS

    def active(self, t_s: float, dt_s: float = 0.125) -> bool:
        """Whether the fault acts at time ``t_s`` (a one-step time jump: the step of ``at_s``)."""
        eps = 1e-9
        if t_s + eps < self.at_s:
            return False
        if self.for_s is None:
            return self.kind != "time_jump" or t_s < self.at_s + dt_s - eps
        return t_s < self.at_s + self.for_s - eps

    def label(self) -> str:
        """Short text for logs and the trace (``sensor_bias:depth_m``, ``link_cut:hil``)."""
        if self.is_link:
            return f"{self.kind}:{self.link}"
        if self.kind == "time_jump":
            return self.kind
        return f"{self.kind}:{self.channel}"


def active_faults(faults: tuple[Fault, ...] | list[Fault], t_s: float) -> list[Fault]:
    """The faults acting at ``t_s``, in declaration order."""
    return [f for f in faults if f.active(t_s)]


# --- MAV_CMD_INJECT_FAILURE (COMMAND_LONG 420) ------------------------------------------

#: FAILURE_UNIT -> channel of the sensor faults (the VIO unit is the velocity sensor: VISION_SPEED_ESTIMATE).
UNIT_CHANNEL = {
    mavlink.FAILURE_UNIT_SENSOR_BARO: "depth_m",
    mavlink.FAILURE_UNIT_SENSOR_GYRO: "pitch_rate_rad_s",
    mavlink.FAILURE_UNIT_SENSOR_ACCEL: "pitch_rad",
    mavlink.FAILURE_UNIT_SENSOR_VIO: "depth_rate_m_s",
}
#: FAILURE_TYPE -> sensor fault kind (WRONG takes the bias in param4).
SENSOR_TYPE_KIND = {
    mavlink.FAILURE_TYPE_OFF: "sensor_dropout",
    mavlink.FAILURE_TYPE_STUCK: "sensor_frozen",
    mavlink.FAILURE_TYPE_GARBAGE: "sensor_nan",
    mavlink.FAILURE_TYPE_WRONG: "sensor_bias",
}
#: FAILURE_TYPE -> link fault kind for FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL
#: (DELAYED: latency param4 s; INTERMITTENT: loss share param4, default 0.5).
LINK_TYPE_KIND = {
    mavlink.FAILURE_TYPE_OFF: "link_cut",
    mavlink.FAILURE_TYPE_DELAYED: "link_latency",
    mavlink.FAILURE_TYPE_INTERMITTENT: "link_loss",
    mavlink.FAILURE_TYPE_GARBAGE: "link_duplicate",
    mavlink.FAILURE_TYPE_SLOW: "link_reorder",
}
#: param3 (instance) -> link, for FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL (the ground link is the ground station's end).
INSTANCE_LINK = {0: "hil", 1: "cage"}
#: GPS WRONG: a time-stamp jump of param4 s on the next step (GPS is the time source a vehicle trusts).
TIME_UNIT = mavlink.FAILURE_UNIT_SENSOR_GPS


class InjectRefused(ValueError):
    """An INJECT_FAILURE the sim bridge cannot apply; ``result`` is the MAV_RESULT to answer."""

    def __init__(self, reason: str, result: int) -> None:
        super().__init__(reason)
        self.result = result


@dataclass(frozen=True)
class Injection:
    """What an INJECT_FAILURE asks: a fault to start now, or (``fault`` None) the faults to clear."""

    fault: Fault | None
    clear_channel: str | None = None
    clear_link: str | None = None


def decode_inject(unit: int, failure_type: int, instance: int, value: float, now_s: float) -> Injection:
    """The fault an INJECT_FAILURE (param1 unit, param2 type, param3 instance, param4 value) starts at ``now_s``.

    FAILURE_TYPE_OK clears the live faults of that unit (of that link for MAVLINK_SIGNAL).

    Raises
    ------
    InjectRefused
        UNSUPPORTED for a unit or type with no fault here, DENIED for a bad instance or value.
    """
    if unit == TIME_UNIT:
        if failure_type != mavlink.FAILURE_TYPE_WRONG:
            raise InjectRefused("GPS (time source): only WRONG (a time jump of param4 s) is simulated",
                                mavlink.MAV_RESULT_UNSUPPORTED)
        _need_finite(value, "time jump (param4, s)")
        return Injection(Fault("time_jump", now_s, None, value=value))
    if unit == mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL:
        if instance not in INSTANCE_LINK:
            raise InjectRefused(f"MAVLINK_SIGNAL instance {instance}: 0 = hil, 1 = cage (ground: the ground "
                                "station's --faults)", mavlink.MAV_RESULT_DENIED)
        link = INSTANCE_LINK[instance]
        if failure_type == mavlink.FAILURE_TYPE_OK:
            return Injection(None, clear_link=link)
        kind = LINK_TYPE_KIND.get(failure_type)
        if kind is None:
            raise InjectRefused(f"MAVLINK_SIGNAL: failure type {failure_type} is not simulated",
                                mavlink.MAV_RESULT_UNSUPPORTED)
        v = None
        if kind == "link_latency":
            v = _need_finite(value, "latency (param4, s)")
            if v < 0:
                raise InjectRefused(f"latency {v:g} s must be >= 0", mavlink.MAV_RESULT_DENIED)
            if v > MAX_LATENCY_S:
                raise InjectRefused(f"latency {v:g} s must be <= {MAX_LATENCY_S:g} s", mavlink.MAV_RESULT_DENIED)
        elif kind == "link_loss":
            v = 0.5 if math.isnan(value) or value == 0 else value
            if not 0.0 <= v <= 1.0:
                raise InjectRefused(f"loss share {v:g} must be in [0, 1]", mavlink.MAV_RESULT_DENIED)
        return Injection(Fault(kind, now_s, None, value=v, link=link))
    channel = UNIT_CHANNEL.get(unit)
    if channel is None:
        raise InjectRefused(f"failure unit {unit} has no sensor here (BARO depth, GYRO pitch rate, ACCEL pitch, "
                            "VIO depth rate, GPS time, MAVLINK_SIGNAL links)", mavlink.MAV_RESULT_UNSUPPORTED)
    if failure_type == mavlink.FAILURE_TYPE_OK:
        return Injection(None, clear_channel=channel)
    kind = SENSOR_TYPE_KIND.get(failure_type)
    if kind is None:
        raise InjectRefused(f"failure type {failure_type} is not simulated for sensors (OFF, STUCK, GARBAGE, WRONG)",
                            mavlink.MAV_RESULT_UNSUPPORTED)
    v = _need_finite(value, "bias (param4)") if kind == "sensor_bias" else None
    return Injection(Fault(kind, now_s, None, channel=channel, value=v))


def _need_finite(value: float, what: str) -> float:
    if not math.isfinite(value):
        raise InjectRefused(f"{what} must be a finite number, got {value}", mavlink.MAV_RESULT_DENIED)
    return float(value)
