"""The MAVLink message mapping: the one place that says which message carries what.

Every process (sim bridge, vehicle agent, ground station) builds and reads its frames
through this module, so the units, scalings and frames of the whole system are declared
here and documented in ``docs/protocol.md``. Messages are pymavlink's MAVLink 2 ``common``
dialect; nothing custom, so mavutil, MAVProxy and mavlogdump read every frame.

Precision: MAVLink floats are float32. Depth, depth rate, pitch rate, the planes and the
cage depth are carried as float32 (depth 3 m is resolved to 2.4e-7 m); pitch as a float32
quaternion. Times are integers (``time_usec``, ``time_boot_ms``) and exact at the 8 Hz
step (0.125 s = 125 ms = 125000 us). Applying exactly these roundings at the same
boundaries in the in-process loop moves the sea-trial depth trace by at most 4.1e-8 m
(``tests/protocol/test_messages.py`` measures it), far inside the 1e-6 m the lockstep
test asks for, so no non-standard high-precision field is needed.

Identities (``srcSystem``, ``srcComponent``):

==============  =========  ==========================================
node            system id  component id
==============  =========  ==========================================
vehicle agent   1 (``-``)  1 (MAV_COMP_ID_AUTOPILOT1)
sim bridge      1 (same)   ``SIM_COMPID`` 220 (the vehicle's hardware)
cage sensor     100        ``CAGE_COMPID`` 1 (the ship's cage sensor)
ground station  255        190 (MAV_COMP_ID_MISSIONPLANNER)
==============  =========  ==========================================
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from cagetrack.errors import CagetrackError, NonFiniteInputError, OutOfRangeError
from cagetrack.modes import Mode

mav = mavlink  # re-export: the dialect every node uses

VEHICLE_SYSID = 1
VEHICLE_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
SIM_COMPID = 220
CAGE_SYSID = 100
CAGE_COMPID = 1
GCS_SYSID = 255
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER

#: HIL_ACTUATOR_CONTROLS.controls are normalised to [-1, 1]; full scale is the planes'
#: mechanical travel of 1 rad (LinearPlant refuses more), so controls[0] reads in radians.
PLANES_FULL_SCALE_RAD = 1.0
#: SERVO_OUTPUT_RAW: 1500 us centre, +-500 us at +-PLANES_FULL_SCALE_RAD.
SERVO_CENTRE_US = 1500
SERVO_HALF_RANGE_US = 500
#: HIL_SENSOR.fields_updated bits we fill: ygyro (pitch rate) and pressure altitude.
HIL_SENSOR_YGYRO = 1 << 4
HIL_SENSOR_PRESSURE_ALT = 1 << 11
HIL_SENSOR_FIELDS = HIL_SENSOR_YGYRO | HIL_SENSOR_PRESSURE_ALT
#: Sea water, for HIL_SENSOR.abs_pressure (telemetry only; depth travels as pressure_alt).
SURFACE_PRESSURE_HPA = 1013.25
HPA_PER_M = 1025.0 * 9.80665 / 100.0

#: SET_POSITION_TARGET_LOCAL_NED type_mask: use z and vz only (ignore x, y, vx, vy,
#: accelerations, yaw, yaw rate).
SETPOINT_TYPE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)

#: NAMED_VALUE_FLOAT names (<= 10 chars) for the controller's internals (SI units).
NAMED_VALUES = {
    "error_m": "ERR_M",       # depth - tracked target
    "command_m": "CMD_M",     # depth the active controller aims at
    "ucomp_rad": "UCOMP",     # compensator output
    "ufb_rad": "UFB",         # state feedback
    "xcom1": "XCOM1",         # compensator states (Appendix E)
    "xcom2": "XCOM2",
    "sigma": "SIGMA",         # sliding surface
}

#: Mission items: MissionItem.kind <-> MAV_CMD (MISSION_ITEM_INT, frame MAV_FRAME_LOCAL_NED).
#: hold_depth: NAV_LOITER_TIME, param1 = duration s, z = depth m (NED down).
#: track_cage: NAV_GUIDED_ENABLE (follow an external target), param1 = 1, param2 = duration s.
#: surface:    NAV_RETURN_TO_LAUNCH, param1 = duration s.
#: A duration of 0 means "until told otherwise" (MissionItem's inf).
MISSION_CMDS = {
    "hold_depth": mavlink.MAV_CMD_NAV_LOITER_TIME,
    "track_cage": mavlink.MAV_CMD_NAV_GUIDED_ENABLE,
    "surface": mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
}
MISSION_KINDS = {v: k for k, v in MISSION_CMDS.items()}

SEVERITY = {"info": mavlink.MAV_SEVERITY_INFO, "notice": mavlink.MAV_SEVERITY_NOTICE,
            "warning": mavlink.MAV_SEVERITY_WARNING, "error": mavlink.MAV_SEVERITY_ERROR,
            "critical": mavlink.MAV_SEVERITY_CRITICAL}  # critical: a failsafe acting


def new_mav(sysid: int, compid: int) -> mavlink.MAVLink:
    """An encoder/decoder with this node's identity (robust parsing: bad frames are objects)."""
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.robust_parsing = True
    return m


def us(t_s: float) -> int:
    """Seconds to integer microseconds (exact at the 8 Hz step)."""
    return int(round(t_s * 1e6))


def ms(t_s: float) -> int:
    """Seconds to integer milliseconds (exact at the 8 Hz step)."""
    return int(round(t_s * 1e3))


def _finite(**kw: float) -> None:
    for name, v in kw.items():
        if not math.isfinite(v):
            raise NonFiniteInputError(f"{name} = {v} is not finite")


#: The largest magnitude a MAVLink float (float32) field carries; pymavlink's pack raises beyond it.
FLOAT32_MAX = 3.4028234663852886e38
INT32_MAX = 2**31 - 1


def _fits_float32(**kw: float) -> None:
    """Refuse a finite value a float32 field cannot carry (so it never fails in pymavlink's pack)."""
    for name, v in kw.items():
        if abs(v) > FLOAT32_MAX:
            raise OutOfRangeError(f"{name} = {v:g} does not fit a MAVLink float (float32)")


# --- hardware boundary (sim bridge <-> vehicle agent), PX4 HIL pattern -----------------

@dataclass(frozen=True)
class HilSample:
    """A decoded sensor step: what the vehicle's sensors read at ``t_s``."""

    t_s: float
    depth_m: float
    pitch_rad: float
    pitch_rate_rad_s: float
    depth_rate_m_s: float
    #: Fields that did not come (HIL_SENSOR lost, or fields_updated not flagging them): NaN here.
    missing: tuple[str, ...] = ()

    @property
    def time_usec(self) -> int:
        """The step's stamp."""
        return us(self.t_s)


def hil_sensor_msgs(t_s: float, depth_m: float, pitch_rad: float, pitch_rate_rad_s: float,
                    depth_rate_m_s: float) -> list[mavlink.MAVLink_message]:
    """The three frames of one sensor step, all stamped ``time_usec``.

    HIL_STATE_QUATERNION (attitude): quaternion of (roll 0, pitch, yaw 0), pitchspeed =
    pitch rate (rad/s), vz = depth rate (cm/s, for tools only), alt = -depth (mm, for tools).
    VISION_SPEED_ESTIMATE (the velocity sensor, as a DVL reports to ArduSub): z = depth rate
    (m/s, NED down, float32); HIL_STATE_QUATERNION's int16 cm/s would quantise it to
    0.01 m/s, too coarse for identification (heave comes from the depth rate).
    HIL_SENSOR (the step trigger, as PX4's lockstep, sent last): pressure_alt = -depth (m,
    float32), ygyro = pitch rate (rad/s), abs_pressure = hydrostatic pressure (hPa).
    """
    _finite(t_s=t_s, depth_m=depth_m, pitch_rad=pitch_rad, pitch_rate_rad_s=pitch_rate_rad_s,
            depth_rate_m_s=depth_rate_m_s)
    _fits_float32(abs_pressure_hpa=SURFACE_PRESSURE_HPA + HPA_PER_M * depth_m, pitch_rate_rad_s=pitch_rate_rad_s,
                  depth_rate_m_s=depth_rate_m_s)
    t = us(t_s)
    q = [math.cos(pitch_rad / 2.0), 0.0, math.sin(pitch_rad / 2.0), 0.0]
    # the int16 / int32 fields are for tools only: clamped, as they cannot carry every depth
    vz_cm = max(-32767, min(32767, int(round(depth_rate_m_s * 100.0))))
    alt_mm = max(-INT32_MAX, min(INT32_MAX, int(round(-depth_m * 1000.0))))
    state = mavlink.MAVLink_hil_state_quaternion_message(
        t, q, 0.0, pitch_rate_rad_s, 0.0, 0, 0, alt_mm, 0, 0, vz_cm, 0, 0, 0, 0, 0)
    speed = mavlink.MAVLink_vision_speed_estimate_message(t, 0.0, 0.0, depth_rate_m_s)
    sensor = mavlink.MAVLink_hil_sensor_message(
        t, 0.0, 0.0, 0.0, 0.0, pitch_rate_rad_s, 0.0, 0.0, 0.0, 0.0,
        SURFACE_PRESSURE_HPA + HPA_PER_M * depth_m, 0.0, -depth_m, 15.0, HIL_SENSOR_FIELDS, 0)
    return [state, speed, sensor]


#: The frames of one sensor step (:func:`hil_sensor_msgs`).
HIL_STEP_MESSAGES = ("HIL_STATE_QUATERNION", "VISION_SPEED_ESTIMATE", "HIL_SENSOR")


def stamp_us(msg: mavlink.MAVLink_message) -> int:
    """A HIL step frame's ``time_usec`` (VISION_SPEED_ESTIMATE calls it ``usec``)."""
    return int(msg.usec if msg.get_type() == "VISION_SPEED_ESTIMATE" else msg.time_usec)


class SensorStepError(CagetrackError):
    """A sensor step that joined but cannot be used as it is.

    Attributes
    ----------
    partial : HilSample
        The step with NaN where a value is missing or not finite (the vehicle still answers it,
        with its failsafe's planes).
    """

    def __init__(self, text: str, partial: HilSample) -> None:
        super().__init__(text)
        self.partial = partial


class NonFiniteSensorStep(SensorStepError, NonFiniteInputError):
    """A sensor step with a NaN or infinite value."""


class MissingSensorField(SensorStepError):
    """A sensor step without a value: HIL_SENSOR never came, or its fields_updated does not flag it."""


class HilAssembler:
    """Joins the frames of one sensor step (:data:`HIL_STEP_MESSAGES`, same ``time_usec``) into a sample."""

    def __init__(self, keep: int = 64) -> None:
        self._books: dict[str, dict[int, mavlink.MAVLink_message]] = {k: {} for k in HIL_STEP_MESSAGES}
        self._keep = keep

    def add(self, msg: mavlink.MAVLink_message) -> HilSample | None:
        """Feed a frame; returns the sample once every frame of its step is in.

        Raises NonFiniteInputError for a sensor value that is not finite; CagetrackError
        for a frame that is not part of a sensor step.
        """
        kind = msg.get_type()
        if kind not in self._books:
            raise CagetrackError(f"{kind} is not a sensor-step frame ({', '.join(HIL_STEP_MESSAGES)})")
        t = stamp_us(msg)
        book = self._books[kind]
        book.pop(t, None)  # a resend moves to the back: eviction is by arrival
        book[t] = msg
        # Evict the earliest *arrived*, not the smallest stamp: frames stamped far ahead by a
        # sender must not push out every real frame (each would be the smallest on arrival).
        while len(book) > self._keep:
            del book[next(iter(book))]
        if all(t in b for b in self._books.values()):
            books = self._books
            return decode_hil(books["HIL_STATE_QUATERNION"].pop(t), books["HIL_SENSOR"].pop(t),
                              books["VISION_SPEED_ESTIMATE"].pop(t))
        return None

    def without_sensor(self, before_us: int) -> list[HilSample]:
        """Steps stamped before ``before_us`` whose attitude and speed came but whose HIL_SENSOR did not.

        Taken out of the assembler, oldest first, with the depth NaN (the vehicle answers them as
        steps without a depth; a HIL_SENSOR arriving later for one of them is too late).
        """
        books = self._books
        state, speed, sensor = books["HIL_STATE_QUATERNION"], books["VISION_SPEED_ESTIMATE"], books["HIL_SENSOR"]
        out = []
        for t in sorted(u for u in state if u < before_us and u in speed and u not in sensor):
            out.append(_raw_hil(t, state.pop(t), None, speed.pop(t)))
        return out

    def waiting(self) -> list[int]:
        """Stamps with an attitude and a speed frame but no HIL_SENSOR yet."""
        books = self._books
        return sorted(u for u in books["HIL_STATE_QUATERNION"]
                      if u in books["VISION_SPEED_ESTIMATE"] and u not in books["HIL_SENSOR"])


def _raw_hil(t_us: int, state: mavlink.MAVLink_message, sensor: mavlink.MAVLink_message | None,
             speed: mavlink.MAVLink_message) -> HilSample:
    """The step's values as they came, NaN where one is missing (no sensor frame, or not flagged updated)."""
    q = state.attitude_quaternion
    q0, q2 = float(q[0]), float(q[2])
    # atan2 of an infinite component is finite: a non-finite component makes the pitch NaN
    pitch = 2.0 * math.atan2(q2, q0) if math.isfinite(q0) and math.isfinite(q2) else math.nan
    depth = rate = math.nan
    missing = []
    fields = int(sensor.fields_updated) if sensor is not None else 0
    if fields & HIL_SENSOR_PRESSURE_ALT:  # fields_updated = 0 is "no depth", never depth 0
        depth = -float(sensor.pressure_alt)  # type: ignore[union-attr]
    else:
        missing.append("depth_m")
    if fields & HIL_SENSOR_YGYRO:
        rate = float(sensor.ygyro)  # type: ignore[union-attr]
    else:
        missing.append("pitch_rate_rad_s")
    return HilSample(t_us / 1e6, depth, pitch, rate, float(speed.z), tuple(missing))


def decode_hil(state: mavlink.MAVLink_message, sensor: mavlink.MAVLink_message,
               speed: mavlink.MAVLink_message) -> HilSample:
    """The sample of a sensor step (see :func:`hil_sensor_msgs` for the fields).

    Raises NonFiniteSensorStep for a value that is not finite, MissingSensorField for a value
    HIL_SENSOR's fields_updated does not flag; both carry the step as it came (``partial``).
    """
    q = state.attitude_quaternion
    sample = _raw_hil(int(sensor.time_usec), state, sensor, speed)
    fields = int(sensor.fields_updated)
    missing = [name for bit, name in ((HIL_SENSOR_PRESSURE_ALT, "depth_m (pressure_alt)"),
                                      (HIL_SENSOR_YGYRO, "pitch_rate_rad_s (ygyro)")) if not fields & bit]
    # atan2 of an infinite component is finite: check the components themselves
    values = {"q0": float(q[0]), "q2": float(q[2]), "depth_m": -float(sensor.pressure_alt),
              "pitch_rate_rad_s": float(sensor.ygyro), "depth_rate_m_s": float(speed.z)}
    for name, v in values.items():
        if not math.isfinite(v):
            raise NonFiniteSensorStep(f"{name} = {v} is not finite", sample)
    if missing:
        raise MissingSensorField(f"HIL_SENSOR fields_updated {fields:#x} flags no {', '.join(missing)}", sample)
    return sample


def actuator_msg(time_usec: int, planes_rad: float) -> mavlink.MAVLink_message:
    """HIL_ACTUATOR_CONTROLS: controls[0] = planes / PLANES_FULL_SCALE_RAD, time echoed."""
    _finite(planes_rad=planes_rad)
    if not -PLANES_FULL_SCALE_RAD <= planes_rad <= PLANES_FULL_SCALE_RAD:  # the control is normalised to -1 .. 1
        raise OutOfRangeError(f"planes {planes_rad} rad beyond the full scale +-{PLANES_FULL_SCALE_RAD} rad")
    controls = [planes_rad / PLANES_FULL_SCALE_RAD] + [0.0] * 15
    return mavlink.MAVLink_hil_actuator_controls_message(
        time_usec, controls, mavlink.MAV_MODE_FLAG_HIL_ENABLED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0)


def decode_actuator(msg: mavlink.MAVLink_message) -> tuple[int, float]:
    """(time_usec, planes_rad) of a HIL_ACTUATOR_CONTROLS; a non-finite or out-of-range control is refused."""
    control = float(msg.controls[0])
    _finite(planes_rad=control)
    if not -1.0 <= control <= 1.0:  # MAVLink's controls are normalised to -1 .. 1
        raise OutOfRangeError(f"planes control {control} outside -1 .. 1")
    return int(msg.time_usec), control * PLANES_FULL_SCALE_RAD


# --- the cage: ship's sensor -> ground station -> vehicle --------------------------------

def cage_sensor_msg(t_s: float, depth_m: float, rate_m_s: float) -> mavlink.MAVLink_message:
    """LOCAL_POSITION_NED from the cage system: z = cage depth (m), vz = its rate (m/s)."""
    _finite(depth_m=depth_m, rate_m_s=rate_m_s)
    _fits_float32(depth_m=depth_m, rate_m_s=rate_m_s)
    return mavlink.MAVLink_local_position_ned_message(ms(t_s), 0.0, 0.0, depth_m, 0.0, 0.0, rate_m_s)


def setpoint_msg(target_system: int, depth_m: float, rate_m_s: float, stamp_s: float,
                 target_component: int = VEHICLE_COMPID) -> mavlink.MAVLink_message:
    """SET_POSITION_TARGET_LOCAL_NED: z = cage depth (NED, down, m), vz = rate, time measured.

    No finiteness check here on purpose: the vehicle is the one that refuses bad setpoints
    (and the tests send bad ones through this function).
    """
    return mavlink.MAVLink_set_position_target_local_ned_message(
        ms(stamp_s), target_system, target_component, mavlink.MAV_FRAME_LOCAL_NED, SETPOINT_TYPE_MASK,
        0.0, 0.0, depth_m, 0.0, 0.0, rate_m_s, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Setpoint:
    """A decoded cage-depth setpoint."""

    depth_m: float
    rate_m_s: float
    stamp_s: float


def decode_setpoint(msg: mavlink.MAVLink_message) -> Setpoint:
    """The setpoint of a SET_POSITION_TARGET_LOCAL_NED (or a cage LOCAL_POSITION_NED).

    Raises CagetrackError on a frame other than LOCAL_NED, a type_mask that ignores z (no
    depth in it), or a non-finite value.
    """
    is_target = msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    if is_target and msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
        raise CagetrackError(f"setpoint frame {msg.coordinate_frame} is not MAV_FRAME_LOCAL_NED (1)")
    if is_target and msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE:
        raise CagetrackError(f"setpoint type_mask 0x{msg.type_mask:x} ignores z: it carries no depth")
    vz = float(msg.vz)
    if is_target and msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE:
        vz = 0.0
    sp = Setpoint(float(msg.z), vz, int(msg.time_boot_ms) / 1e3)
    if not math.isfinite(sp.depth_m) or not math.isfinite(sp.rate_m_s):
        raise NonFiniteInputError(f"setpoint z = {sp.depth_m}, vz = {sp.rate_m_s} is not finite")
    return sp


def target_msg(t_s: float, depth_m: float, rate_m_s: float) -> mavlink.MAVLink_message:
    """POSITION_TARGET_LOCAL_NED: the target the vehicle tracks now."""
    return mavlink.MAVLink_position_target_local_ned_message(
        ms(t_s), mavlink.MAV_FRAME_LOCAL_NED, SETPOINT_TYPE_MASK, 0.0, 0.0, depth_m, 0.0, 0.0, rate_m_s,
        0.0, 0.0, 0.0, 0.0, 0.0)


# --- vehicle telemetry and status --------------------------------------------------------

def heartbeat_vehicle(mode: Mode, active: bool = True) -> mavlink.MAVLink_message:
    """HEARTBEAT of the vehicle: MAV_TYPE_SUBMARINE, ArduPilot autopilot, custom_mode = Mode."""
    state = mavlink.MAV_STATE_ACTIVE if active else mavlink.MAV_STATE_STANDBY
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             base, int(mode), state, 3)


def heartbeat_other(mav_type: int) -> mavlink.MAVLink_message:
    """HEARTBEAT of a node that is not the vehicle (ground station, simulator, cage)."""
    return mavlink.MAVLink_heartbeat_message(mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mavlink.MAV_STATE_ACTIVE, 3)


def planes_to_servo_us(planes_rad: float) -> int:
    """SERVO_OUTPUT_RAW value of a planes angle (1500 +- 500 us over +-1 rad)."""
    return int(round(SERVO_CENTRE_US + SERVO_HALF_RANGE_US * planes_rad / PLANES_FULL_SCALE_RAD))


def servo_us_to_planes(raw_us: float) -> float:
    """Planes angle (rad) of a SERVO_OUTPUT_RAW value: the inverse of :func:`planes_to_servo_us`."""
    return (float(raw_us) - SERVO_CENTRE_US) / SERVO_HALF_RANGE_US * PLANES_FULL_SCALE_RAD


def telemetry_msgs(t_s: float, depth_m: float, pitch_rad: float, pitch_rate_rad_s: float,
                   depth_rate_m_s: float, planes_rad: float, internals: dict[str, float | None],
                   target: tuple[float, float] | None) -> list[mavlink.MAVLink_message]:
    """One telemetry set (8 Hz): ATTITUDE, LOCAL_POSITION_NED, SERVO_OUTPUT_RAW,
    SCALED_PRESSURE, VFR_HUD, NAMED_VALUE_FLOAT per controller internal,
    POSITION_TARGET_LOCAL_NED if tracking.

    ``internals`` maps :data:`NAMED_VALUES` keys to values (None: not sent).
    """
    t_ms = ms(t_s)
    out: list[mavlink.MAVLink_message] = [
        mavlink.MAVLink_attitude_message(t_ms, 0.0, pitch_rad, 0.0, 0.0, pitch_rate_rad_s, 0.0),
        mavlink.MAVLink_local_position_ned_message(t_ms, 0.0, 0.0, depth_m, 0.0, 0.0, depth_rate_m_s),
        mavlink.MAVLink_servo_output_raw_message(us(t_s), 0, planes_to_servo_us(planes_rad),
                                                 0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_named_value_float_message(t_ms, b"PLANES", planes_rad),
        # What ArduSub ground stations read depth from: the pressure sensor and the HUD.
        mavlink.MAVLink_scaled_pressure_message(t_ms, SURFACE_PRESSURE_HPA + HPA_PER_M * depth_m, 0.0, 1500),
        mavlink.MAVLink_vfr_hud_message(0.0, 0.0, 0, 0, -depth_m, -depth_rate_m_s),
    ]
    for key, name in NAMED_VALUES.items():
        v = internals.get(key)
        if v is not None and math.isfinite(v):
            out.append(mavlink.MAVLink_named_value_float_message(t_ms, name.encode(), float(v)))
    if target is not None:
        out.append(target_msg(t_s, target[0], target[1]))
    return out


def _u16(n: int) -> int:
    return max(0, min(0xFFFF, int(n)))


def sys_status_msg(drop_rate_pct: float, errors_comm: int, bad_crc: int, bad_framing: int, unknown_id: int,
                   refused: int) -> mavlink.MAVLink_message:
    """SYS_STATUS with the link error counts (1 Hz on the ground link); no battery, no sensor bits.

    ``drop_rate_comm`` = ``drop_rate_pct`` (share of the frames received in the last second that were
    dropped, in %; the field is c%, 0 .. 10000). ``errors_comm``: frames dropped on every link since start
    (bad, refused by the vehicle, or turned away by a full queue). ``errors_count1`` bad CRC,
    ``errors_count2`` bad framing (bad prefix, truncated, malformed), ``errors_count3`` unknown message id,
    ``errors_count4`` refused by the vehicle (wrong target, unknown parameter, a sensor step refused ...).
    Counts saturate at 65535 (uint16): the rate, not the count, says a flood is going on.
    """
    return mavlink.MAVLink_sys_status_message(
        0, 0, 0, 0, 0xFFFF, -1, -1, _u16(round(drop_rate_pct * 100.0)), _u16(errors_comm), _u16(bad_crc),
        _u16(bad_framing), _u16(unknown_id), _u16(refused))


def statustext_msgs(text: str, severity: str = "info", msg_id: int = 0) -> list[mavlink.MAVLink_message]:
    """STATUSTEXT frames of ``text``; longer than 50 chars is chunked (MAVLink 2 id/chunk_seq)."""
    sev = SEVERITY.get(severity, mavlink.MAV_SEVERITY_INFO)
    raw = text.encode("utf-8", "replace")
    if len(raw) <= 50:
        return [mavlink.MAVLink_statustext_message(sev, raw, 0, 0)]
    chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)]
    if len(chunks[-1]) == 50:
        chunks.append(b"")  # a chunk shorter than 50 bytes ends the text
    return [mavlink.MAVLink_statustext_message(sev, c, msg_id or 1, i) for i, c in enumerate(chunks)]


#: STATUSTEXT.text is char[50]: a chunk this long (without a NUL) has more to follow.
STATUSTEXT_CHUNK_BYTES = 50
#: Put where chunks of a text were lost (as MAVProxy marks them).
LOST_CHUNK_MARK = " ... "


@dataclass(frozen=True)
class StatusText:
    """One text a sender said, joined from its STATUSTEXT chunks.

    Attributes
    ----------
    sysid, compid : int
        The sender.
    severity : int
        MAV_SEVERITY of its first chunk.
    text : str
        The text (UTF-8), with :data:`LOST_CHUNK_MARK` where chunks were lost.
    complete : bool
        False when chunks were lost (a gap, a missing first or last chunk).
    """

    sysid: int
    compid: int
    severity: int
    text: str
    complete: bool = True


@dataclass
class _PendingText:
    msg_id: int
    severity: int
    next_seq: int
    parts: list[bytes]
    complete: bool


def _chunk_bytes(msg: mavlink.MAVLink_message) -> tuple[bytes, bool]:
    """(text bytes, is the last chunk) of a STATUSTEXT.

    pymavlink keeps the raw field (``_text_raw``; ``text`` is decoded as ASCII), so UTF-8
    split across chunks joins back; a raw field is NUL-padded to 50 bytes once decoded
    from the wire, and a NUL means this is the last chunk.
    """
    raw = getattr(msg, "_text_raw", None)
    if not isinstance(raw, bytes | bytearray):
        raw = str(msg.text).encode("utf-8", "replace")
    raw = bytes(raw)
    data = raw.split(b"\x00", 1)[0]
    return data, b"\x00" in raw or len(raw) < STATUSTEXT_CHUNK_BYTES


class StatusTextAssembler:
    """MAVLink 2 STATUSTEXT chunks (``id``, ``chunk_seq``) joined back into texts, per sender.

    The receiving side of :func:`statustext_msgs`. Rules, per sender (sysid, compid), which
    sends the chunks of one text back to back (as :func:`statustext_msgs` and ArduPilot do):

    - ``id`` 0: a text of one frame, complete as it is;
    - ``id`` > 0: chunks ``chunk_seq`` 0, 1, ... of one text; it is complete at a chunk
      shorter than 50 bytes or holding a NUL;
    - a lost chunk (``chunk_seq`` jumps ahead, or the text starts after chunk 0) is marked
      with :data:`LOST_CHUNK_MARK` and assembly goes on, so the rest of a reason is still read;
    - a frame that does not continue the text in progress (another ``id``, ``id`` 0, or
      ``chunk_seq`` 0 again): that text lost its last chunk and is flushed as it is
      (``complete`` False, mark at the end), before the new frame is read;
    - a repeated chunk (same ``id``, ``chunk_seq`` already seen) is ignored.

    Nothing is ever dropped silently: :meth:`flush` hands out what is still in progress
    (the end of a recording, an operator command that stops listening). Memory is bounded
    whatever senders say: at most ``max_senders`` texts in progress (a new sender beyond
    flushes the oldest, ``complete`` False) and ``max_chunks`` chunks per text (256 is
    every ``chunk_seq``).
    """

    def __init__(self, max_senders: int = 32, max_chunks: int = 256) -> None:
        self._pending: dict[tuple[int, int], _PendingText] = {}
        self.max_senders = max_senders
        self.max_chunks = max_chunks

    def add(self, msg: mavlink.MAVLink_message) -> list[StatusText]:
        """Feed a STATUSTEXT; the texts it completes (none, one, or a flushed one and one)."""
        sender = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        data, last = _chunk_bytes(msg)
        msg_id, seq, severity = int(getattr(msg, "id", 0)), int(getattr(msg, "chunk_seq", 0)), int(msg.severity)
        out: list[StatusText] = []
        p = self._pending.get(sender)
        if p is not None and p.msg_id == msg_id and 0 < seq < p.next_seq:
            return out  # a repeat of a chunk already in
        if p is not None and (p.msg_id != msg_id or seq == 0):
            out.append(self._finish(sender, lost_end=True))
            p = None
        if msg_id == 0:
            return [*out, StatusText(*sender, severity, data.decode("utf-8", "replace"))]
        if p is None:
            if len(self._pending) >= self.max_senders:
                out.append(self._finish(next(iter(self._pending)), lost_end=True))
            p = self._pending[sender] = _PendingText(msg_id, severity, 0, [], True)
        if len(p.parts) >= self.max_chunks:
            return out
        if seq > p.next_seq:  # chunks lost before this one
            p.parts.append((LOST_CHUNK_MARK if p.parts else LOST_CHUNK_MARK.lstrip()).encode())
            p.complete = False
        p.parts.append(data)
        p.next_seq = seq + 1
        if last:
            out.append(self._finish(sender, lost_end=False))
        return out

    def flush(self) -> list[StatusText]:
        """Every text still in progress, as far as it got (``complete`` False)."""
        return [self._finish(s, lost_end=True) for s in list(self._pending)]

    def _finish(self, sender: tuple[int, int], lost_end: bool) -> StatusText:
        p = self._pending.pop(sender)
        text = b"".join(p.parts).decode("utf-8", "replace") + (LOST_CHUNK_MARK.rstrip() if lost_end else "")
        return StatusText(*sender, p.severity, text, p.complete and not lost_end)


def is_bad(msg: mavlink.MAVLink_message) -> bool:
    """A frame that did not decode: bad CRC, truncated, garbage, or an id not in ``common``.

    (pymavlink names an unknown id ``UNKNOWN_<id>``, so its type string cannot be matched.)
    """
    return isinstance(msg, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown))


def text_of(msg: mavlink.MAVLink_message) -> str:
    """Text of a STATUSTEXT (or PARAM/NAMED_VALUE name) as str."""
    v = msg.text if hasattr(msg, "text") else msg.name
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    return str(v).rstrip("\x00")


def param_value_msg(name: str, value: float, index: int, count: int) -> mavlink.MAVLink_message:
    """PARAM_VALUE (every parameter travels as MAV_PARAM_TYPE_REAL32, value in its unit)."""
    return mavlink.MAVLink_param_value_message(name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32,
                                               count, index)


# PARAM_SET integer types carried byte-wise in the float field (MAVLink parameter protocol): struct format.
_PARAM_BYTEWISE = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


def param_set_value(msg: mavlink.MAVLink_message) -> float:
    """The value of a PARAM_SET as its param_type says.

    REAL32 is the float itself; the integer types (UINT8 .. INT32) sit byte-wise in the float's four
    bytes, as the MAVLink parameter protocol's byte-wise encoding (PX4, QGroundControl) has it.

    Raises
    ------
    ValueError
        For a 64-bit or unknown param_type (they do not fit the float field).
    """
    kind = msg.param_type
    if kind == mavlink.MAV_PARAM_TYPE_REAL32:
        return float(msg.param_value)
    fmt = _PARAM_BYTEWISE.get(kind)
    if fmt is None:
        raise ValueError(f"param_type {kind} not supported (REAL32 or UINT8 .. INT32 byte-wise)")
    raw = struct.pack("<f", msg.param_value)
    return float(struct.unpack_from(fmt, raw)[0])


def param_id(msg: mavlink.MAVLink_message) -> str:
    """The param_id of a PARAM_* message as str."""
    v = msg.param_id
    if isinstance(v, bytes):
        v = v.decode("ascii", "replace")
    return str(v).rstrip("\x00")


def mission_item_msg(target_system: int, target_component: int, seq: int, kind: str, duration_s: float,
                     depth_m: float) -> mavlink.MAVLink_message:
    """MISSION_ITEM_INT of a mission item (see :data:`MISSION_CMDS`)."""
    dur = 0.0 if math.isinf(duration_s) else duration_s
    cmd = MISSION_CMDS[kind]
    p1, p2 = (1.0, dur) if kind == "track_cage" else (dur, 0.0)
    z = depth_m if kind == "hold_depth" else 0.0
    return mavlink.MAVLink_mission_item_int_message(
        target_system, target_component, seq, mavlink.MAV_FRAME_LOCAL_NED, cmd, 1 if seq == 0 else 0, 1,
        p1, p2, 0.0, 0.0, 0, 0, z, mavlink.MAV_MISSION_TYPE_MISSION)


class UnsupportedMissionCommand(CagetrackError):
    """A mission item whose command this vehicle does not fly (MAV_MISSION_UNSUPPORTED)."""


def mission_item_fields(msg: mavlink.MAVLink_message) -> tuple[str, float, float]:
    """(kind, duration_s, depth_m) of a MISSION_ITEM_INT; CagetrackError if not ours.

    Refused: a command not in :data:`MISSION_CMDS`, a frame other than MAV_FRAME_LOCAL_NED
    (in a global frame z is an altitude, up, not a depth), a negative or non-finite duration,
    a non-finite depth.
    """
    kind = MISSION_KINDS.get(int(msg.command))
    if kind is None:
        known = ", ".join(f"{v} ({k})" for k, v in MISSION_CMDS.items())
        raise UnsupportedMissionCommand(f"mission command {msg.command} not supported; known: {known}")
    if msg.frame != mavlink.MAV_FRAME_LOCAL_NED:
        raise CagetrackError(f"mission item frame {msg.frame} is not MAV_FRAME_LOCAL_NED (1)")
    dur = float(msg.param2 if kind == "track_cage" else msg.param1)
    if not math.isfinite(dur) or dur < 0:
        raise CagetrackError(f"mission item duration {dur} must be finite and >= 0")
    depth = float(msg.z) if kind == "hold_depth" else 0.0
    if not math.isfinite(depth):
        raise NonFiniteInputError(f"mission item depth {depth} is not finite")
    return kind, (math.inf if dur == 0 else dur), depth
