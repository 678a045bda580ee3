"""Sensor faults and time jumps: what the vehicle is sent for a step instead of the reading (no I/O).

The link faults are :class:`cagetrack.impair.Impairment`'s; both come from the scenario's
``[[faults]]`` (:class:`cagetrack.faults.Fault`) or a live MAV_CMD_INJECT_FAILURE.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from cagetrack import messages as mm
from cagetrack.faults import CHANNEL_FRAME, CHANNELS, Fault
from sim_bridge.sensors import SensorReading


@dataclass
class StepPlan:
    """What one sensor step sends: the values (NaN where ``nan``), the frames withheld, the stamp shift."""

    reading: SensorReading
    nan: frozenset[str] = frozenset()
    withheld: frozenset[str] = frozenset()  #: HIL frame types not sent (sensor_dropout)
    shift_s: float = 0.0
    active: list[Fault] = field(default_factory=list)

    @property
    def sent(self) -> SensorReading:
        """The values as the vehicle receives them: NaN where sent NaN or where the frame is withheld."""
        gone = {c for c in CHANNELS if c in self.nan or CHANNEL_FRAME[c] in self.withheld}
        return SensorReading(**{c: math.nan if c in gone else getattr(self.reading, c) for c in CHANNELS})

    def frames(self, t_s: float) -> list[mavlink.MAVLink_message]:
        """The step's HIL frames, stamped ``t_s + shift_s`` (never before 0)."""
        r = self.reading
        finite = {c: 0.0 if c in self.nan else getattr(r, c) for c in CHANNELS}
        msgs = mm.hil_sensor_msgs(max(0.0, t_s + self.shift_s), **finite)
        state, speed, sensor = msgs
        # NaN sent raw, as a broken sensor would: hil_sensor_msgs refuses it
        if "depth_m" in self.nan:
            sensor.pressure_alt = math.nan
            sensor.abs_pressure = math.nan
        if "pitch_rate_rad_s" in self.nan:
            sensor.ygyro = math.nan
            state.pitchspeed = math.nan
        if "pitch_rad" in self.nan:
            state.attitude_quaternion = [math.nan, 0.0, math.nan, 0.0]
        if "depth_rate_m_s" in self.nan:
            speed.z = math.nan
        return [m for m in msgs if m.get_type() not in self.withheld]


class SensorFaults:
    """The sensor faults and time jumps of a run, applied step by step.

    Parameters
    ----------
    faults : iterable of Fault
        Any faults; the link faults among them are ignored here.
    dt_s : float
        The step (a one-step time jump lasts one).
    """

    def __init__(self, faults: list[Fault] | tuple[Fault, ...] = (), dt_s: float = 0.125) -> None:
        self.faults: list[Fault] = [f for f in faults if not f.is_link]
        self.dt_s = dt_s
        self._last: dict[str, float] = {}  # the last value sent per channel, for sensor_frozen

    def plan(self, t_s: float, reading: SensorReading) -> StepPlan:
        """What the step at ``t_s`` sends for ``reading`` (the sensors' true-plus-noise values)."""
        active = [f for f in self.faults if f.active(t_s, self.dt_s)]
        values = dataclasses.asdict(reading)
        nan: set[str] = set()
        withheld: set[str] = set()
        shift = 0.0
        for f in active:
            c = f.channel
            if f.kind == "sensor_frozen":
                values[c] = self._last.get(c, values[c])
            elif f.kind == "sensor_stuck":
                values[c] = float(f.value or 0.0)
            elif f.kind == "sensor_bias":
                values[c] += float(f.value or 0.0)
            elif f.kind == "sensor_nan":
                nan.add(c)
            elif f.kind == "sensor_dropout":
                withheld.add(CHANNEL_FRAME[c])
            elif f.kind == "time_jump":
                shift += float(f.value or 0.0)
        for c in CHANNELS:
            if c not in nan:
                self._last[c] = values[c]
        return StepPlan(SensorReading(**values), frozenset(nan), frozenset(withheld), shift, active)
