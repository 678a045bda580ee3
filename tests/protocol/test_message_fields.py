"""Every field of every frame the message layer builds, after the wire, against the MAVLink common
definitions and the mapping docs/protocol.md declares (units, signs, frames, what is left zero); and
the refusals and edge rules of the decoders and assemblers."""

from __future__ import annotations

import math

import pytest

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError, NonFiniteInputError
from cagetrack.modes import Mode

mav = mm.mavlink
#: Sea water: rho = 1025 kg/m^3, g = 9.80665 m/s^2; 1 hPa = 100 Pa.
HPA_PER_M = 1025.0 * 9.80665 / 100.0
F32 = 1e-6  # relative precision of a float32 field


def wire(msgs, sysid=1, compid=1):
    """Pack and parse again, as a peer would see the frames."""
    tx, rx = mm.new_mav(sysid, compid), mm.new_mav(2, 2)
    out = []
    for m in msgs:
        out.extend(rx.parse_buffer(m.pack(tx)) or [])
    assert len(out) == len(msgs)
    return out


# --- the sensor step ----------------------------------------------------------------------------

def test_hil_state_quaternion_fields():
    """Attitude quaternion (w, x, y, z) of roll 0, pitch theta, yaw 0 is (cos theta/2, 0, sin theta/2, 0);
    pitchspeed = q; alt = -depth in mm; vz = depth rate in cm/s; every other field zero."""
    state, _, _ = wire(mm.hil_sensor_msgs(40.125, 3.2345678, -0.0123, 0.0456, 0.2034567))
    assert state.time_usec == 40125000
    w, x, y, z = state.attitude_quaternion
    assert (x, z) == (0.0, 0.0)
    assert w == pytest.approx(math.cos(-0.0123 / 2), rel=F32) and y == pytest.approx(math.sin(-0.0123 / 2), rel=F32)
    assert state.pitchspeed == pytest.approx(0.0456, rel=F32)
    assert (state.rollspeed, state.yawspeed) == (0.0, 0.0)
    assert state.alt == -3235  # mm, up positive: 3.2345678 m down
    assert state.vz == 20  # cm/s, NED down positive
    assert (state.lat, state.lon, state.vx, state.vy, state.ind_airspeed, state.true_airspeed) == (0,) * 6
    assert (state.xacc, state.yacc, state.zacc) == (0, 0, 0)


def test_hil_state_vz_saturates_symmetrically_at_the_int16_range():
    """An out-of-range depth rate is carried as +-32767 cm/s, the same magnitude both ways."""
    up = wire(mm.hil_sensor_msgs(0.0, 3.0, 0.0, 0.0, -400.0))[0].vz
    down = wire(mm.hil_sensor_msgs(0.0, 3.0, 0.0, 0.0, 400.0))[0].vz
    assert (up, down) == (-32767, 32767)


def test_vision_speed_estimate_carries_the_depth_rate_in_z_only():
    """VISION_SPEED_ESTIMATE: usec = the step's stamp, z = depth rate (m/s, NED), x = y = 0."""
    _, speed, _ = wire(mm.hil_sensor_msgs(1.5, 3.0, 0.0, 0.0, -0.25))
    assert speed.usec == 1500000
    assert (speed.x, speed.y, speed.z) == (0.0, 0.0, -0.25)


def test_hil_sensor_fields_are_pitch_rate_pressure_altitude_and_hydrostatic_pressure():
    """HIL_SENSOR: ygyro = q, pressure_alt = -depth, abs_pressure = 1013.25 hPa + rho g depth, fields_updated
    flags exactly YGYRO and PRESSURE_ALT (what is filled); every other sensor zero."""
    _, _, sensor = wire(mm.hil_sensor_msgs(2.0, 10.0, 0.1, -0.03, 0.0))
    assert sensor.ygyro == pytest.approx(-0.03, rel=F32)
    assert sensor.pressure_alt == -10.0
    assert sensor.abs_pressure == pytest.approx(1013.25 + HPA_PER_M * 10.0, rel=F32)  # 2018.4 hPa at 10 m
    assert sensor.fields_updated == mav.HIL_SENSOR_UPDATED_YGYRO | mav.HIL_SENSOR_UPDATED_PRESSURE_ALT
    zeros = (sensor.xacc, sensor.yacc, sensor.zacc, sensor.xgyro, sensor.zgyro, sensor.xmag, sensor.ymag,
             sensor.zmag, sensor.diff_pressure, sensor.id)
    assert zeros == (0,) * 10
    assert -2.0 <= sensor.temperature <= 35.0  # a sea temperature, degC


@pytest.mark.parametrize("field", ["t_s", "depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s"])
def test_hil_sensor_msgs_refuse_every_non_finite_value(field):
    """Each of the five sensor values is checked: NaN in any of them is refused, naming it."""
    values = {"t_s": 1.0, "depth_m": 3.0, "pitch_rad": 0.0, "pitch_rate_rad_s": 0.0, "depth_rate_m_s": 0.0}
    values[field] = math.nan
    with pytest.raises(NonFiniteInputError) as info:
        mm.hil_sensor_msgs(**values)
    assert str(info.value) == f"{field} = nan is not finite"


@pytest.mark.parametrize("what", ["depth", "pitch", "rate", "depth_rate"])
def test_decode_hil_refuses_a_non_finite_value_in_any_frame(what):
    """A NaN depth, pitch, pitch rate or depth rate arriving in a frame is refused, not passed on."""
    state, speed, sensor = mm.hil_sensor_msgs(1.0, 3.0, 0.1, 0.02, 0.1)
    if what == "depth":
        sensor.pressure_alt = math.nan
    elif what == "pitch":
        state.attitude_quaternion = [math.nan, 0.0, math.nan, 0.0]
    elif what == "rate":
        sensor.ygyro = math.inf
    else:
        speed.z = math.nan
    with pytest.raises(NonFiniteInputError):
        mm.decode_hil(state, sensor, speed)


def test_hil_assembler_keeps_the_last_64_stamps_per_frame_kind():
    """With 65 stamps of HIL_SENSOR waiting, the oldest is dropped (bounded memory) and the next kept: its
    step still joins, the dropped one never does."""
    asm = mm.HilAssembler()
    steps = [mm.hil_sensor_msgs(k * 0.125, 3.0, 0.0, 0.0, 0.0) for k in range(65)]
    for s in steps:
        assert asm.add(s[2]) is None
    assert asm.add(steps[0][0]) is None and asm.add(steps[0][1]) is None
    assert asm.add(steps[1][0]) is None
    joined = asm.add(steps[1][1])
    assert joined is not None and joined.t_s == 0.125


def test_hil_assembler_names_the_frames_it_takes():
    """A frame that is not part of a sensor step is refused, listing the three that are."""
    with pytest.raises(CagetrackError) as info:
        mm.HilAssembler().add(mm.actuator_msg(0, 0.0))
    assert str(info.value) == ("HIL_ACTUATOR_CONTROLS is not a sensor-step frame (HIL_STATE_QUATERNION, "
                               "VISION_SPEED_ESTIMATE, HIL_SENSOR)")


# --- actuator, setpoint, cage, target -----------------------------------------------------------

def test_actuator_controls_fields():
    """HIL_ACTUATOR_CONTROLS: 16 controls, controls[0] = planes over the 1 rad full scale, the rest 0; mode
    flags HIL and custom mode enabled; flags 0."""
    msg = mm.actuator_msg(125000, -0.3)
    assert len(msg.controls) == 16
    (act,) = wire([msg])
    assert act.controls[0] == pytest.approx(-0.3 / mm.PLANES_FULL_SCALE_RAD, rel=F32)
    assert list(act.controls[1:]) == [0.0] * 15
    assert act.mode == mav.MAV_MODE_FLAG_HIL_ENABLED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert act.flags == 0 and act.time_usec == 125000


def test_actuator_non_finite_planes_refused_both_ways():
    """NaN planes are refused when building and when decoding the frame."""
    with pytest.raises(NonFiniteInputError):
        mm.actuator_msg(0, math.nan)
    msg = mm.actuator_msg(0, 0.1)
    msg.controls[0] = math.nan
    with pytest.raises(NonFiniteInputError):
        mm.decode_actuator(msg)


def test_setpoint_fields_and_type_mask():
    """SET_POSITION_TARGET_LOCAL_NED: LOCAL_NED, target ids, z = depth, vz = rate, all else 0; the type mask
    ignores x, y, vx, vy, the accelerations, yaw and yaw rate, but not z or vz."""
    (sp,) = wire([mm.setpoint_msg(7, 3.5, -0.1, 12.375, target_component=9)])
    assert (sp.target_system, sp.target_component, sp.time_boot_ms) == (7, 9, 12375)
    assert sp.coordinate_frame == mav.MAV_FRAME_LOCAL_NED
    assert (sp.x, sp.y, sp.z, sp.vx, sp.vy) == (0.0, 0.0, 3.5, 0.0, 0.0)
    assert sp.vz == pytest.approx(-0.1, rel=F32)
    assert (sp.afx, sp.afy, sp.afz, sp.yaw, sp.yaw_rate) == (0.0,) * 5
    ignored = (mav.POSITION_TARGET_TYPEMASK_X_IGNORE, mav.POSITION_TARGET_TYPEMASK_Y_IGNORE,
               mav.POSITION_TARGET_TYPEMASK_VX_IGNORE, mav.POSITION_TARGET_TYPEMASK_VY_IGNORE,
               mav.POSITION_TARGET_TYPEMASK_AX_IGNORE, mav.POSITION_TARGET_TYPEMASK_AY_IGNORE,
               mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE, mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE,
               mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    assert all(sp.type_mask & bit for bit in ignored)
    assert not sp.type_mask & (mav.POSITION_TARGET_TYPEMASK_Z_IGNORE | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
    assert mm.setpoint_msg(1, 3.0, 0.0, 0.0).target_component == mav.MAV_COMP_ID_AUTOPILOT1


def test_setpoint_with_vz_ignored_has_no_rate():
    """A sender that sets VZ_IGNORE gives no rate: the decoded rate is 0 whatever vz holds."""
    msg = mm.setpoint_msg(1, 3.0, 0.7, 1.0)
    msg.type_mask |= mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    d = mm.decode_setpoint(wire([msg])[0])
    assert d.rate_m_s == 0.0 and type(d.rate_m_s) is float and d.depth_m == 3.0


def test_non_finite_setpoint_reason_names_both_values():
    """A NaN rate is refused with the depth and the rate in the reason."""
    (sp,) = wire([mm.setpoint_msg(1, 3.0, math.nan, 1.0)])
    with pytest.raises(NonFiniteInputError) as info:
        mm.decode_setpoint(sp)
    assert str(info.value) == "setpoint z = 3.0, vz = nan is not finite"


def test_cage_sensor_message_fields_and_decoding():
    """The cage sensor's LOCAL_POSITION_NED: time in ms, z = cage depth, vz = its rate, x/y/vx/vy 0; it decodes
    as a setpoint; non-finite values are refused when building."""
    (m,) = wire([mm.cage_sensor_msg(2.5, 4.25, -0.5)])
    assert m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms == 2500
    assert (m.x, m.y, m.z, m.vx, m.vy, m.vz) == (0.0, 0.0, 4.25, 0.0, 0.0, -0.5)
    assert mm.decode_setpoint(m) == mm.Setpoint(4.25, -0.5, 2.5)
    for args in ((1.0, math.nan, 0.0), (1.0, 3.0, math.inf)):
        with pytest.raises(NonFiniteInputError):
            mm.cage_sensor_msg(*args)


def test_target_message_fields():
    """POSITION_TARGET_LOCAL_NED: the tracked depth and rate in z/vz, LOCAL_NED, the setpoint's type mask."""
    (m,) = wire([mm.target_msg(3.0, 3.25, 0.125)])
    assert m.time_boot_ms == 3000 and m.coordinate_frame == mav.MAV_FRAME_LOCAL_NED
    assert m.type_mask == mm.SETPOINT_TYPE_MASK
    assert (m.x, m.y, m.z, m.vx, m.vy, m.vz) == (0.0, 0.0, 3.25, 0.0, 0.0, 0.125)
    assert (m.afx, m.afy, m.afz, m.yaw, m.yaw_rate) == (0.0,) * 5


# --- heartbeats, servo, telemetry ---------------------------------------------------------------

def test_vehicle_heartbeat_fields():
    """A submarine, ArduPilot autopilot, custom mode = the mode number, armed with custom mode, MAVLink 3;
    active or standby."""
    (hb,) = wire([mm.heartbeat_vehicle(Mode.CAGE_TRACKING)])
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.base_mode == mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == int(Mode.CAGE_TRACKING)
    assert hb.system_status == mav.MAV_STATE_ACTIVE and hb.mavlink_version == 3
    (idle,) = wire([mm.heartbeat_vehicle(Mode.SURFACE, active=False)])
    assert idle.system_status == mav.MAV_STATE_STANDBY and idle.custom_mode == int(Mode.SURFACE)


def test_other_heartbeat_fields():
    """A non-vehicle node: its own type, no autopilot, no mode, active, MAVLink 3."""
    (hb,) = wire([mm.heartbeat_other(mav.MAV_TYPE_GCS)])
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode) == (mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID,
                                                                    0, 0)
    assert hb.system_status == mav.MAV_STATE_ACTIVE and hb.mavlink_version == 3


def test_servo_microseconds_are_1500_plus_minus_500_over_plus_minus_1_rad():
    """0 rad is the 1500 us centre, +-1 rad the 2000/1000 us ends, 0.4 rad 1700 us; the inverse gives back
    the angle."""
    assert [mm.planes_to_servo_us(p) for p in (0.0, 1.0, -1.0, 0.4, -0.4)] == [1500, 2000, 1000, 1700, 1300]
    assert [mm.servo_us_to_planes(u) for u in (1500, 2000, 1000, 1700)] == pytest.approx([0.0, 1.0, -1.0, 0.4])
    assert isinstance(mm.planes_to_servo_us(0.1), int)


def test_telemetry_set_fields():
    """One telemetry set: attitude (pitch, pitch rate), position (depth, depth rate), servo, planes, the
    hydrostatic pressure at 15 degC, the HUD's altitude and climb (up positive), the finite internals, the target."""
    msgs = wire(mm.telemetry_msgs(2.5, 4.0, 0.05, -0.01, 0.2, -0.3,
                                  {"error_m": 0.5, "command_m": 3.5, "sigma": None, "xcom1": math.nan}, (3.5, -0.1)))
    types = [m.get_type() for m in msgs]
    assert types == ["ATTITUDE", "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW", "NAMED_VALUE_FLOAT", "SCALED_PRESSURE",
                     "VFR_HUD", "NAMED_VALUE_FLOAT", "NAMED_VALUE_FLOAT", "POSITION_TARGET_LOCAL_NED"]
    att, pos, servo, planes, press, hud, err, cmd, target = msgs
    assert att.time_boot_ms == 2500 and (att.roll, att.yaw, att.rollspeed, att.yawspeed) == (0.0,) * 4
    assert att.pitch == pytest.approx(0.05, rel=F32) and att.pitchspeed == pytest.approx(-0.01, rel=F32)
    assert pos.time_boot_ms == 2500 and (pos.x, pos.y, pos.z, pos.vx, pos.vy) == (0.0, 0.0, 4.0, 0.0, 0.0)
    assert pos.vz == pytest.approx(0.2, rel=F32)
    assert servo.time_usec == 2500000 and servo.port == 0 and servo.servo1_raw == 1350
    assert [getattr(servo, f"servo{i}_raw") for i in range(2, 9)] == [0] * 7
    assert (mm.text_of(planes), planes.time_boot_ms) == ("PLANES", 2500)
    assert planes.value == pytest.approx(-0.3, rel=F32)
    assert press.time_boot_ms == 2500 and press.press_abs == pytest.approx(1013.25 + HPA_PER_M * 4.0, rel=F32)
    assert press.press_diff == 0.0 and press.temperature == 1500  # cdegC
    assert (hud.airspeed, hud.groundspeed, hud.heading, hud.throttle) == (0.0, 0.0, 0, 0)
    assert hud.alt == -4.0 and hud.climb == pytest.approx(-0.2, rel=F32)
    assert [(mm.text_of(m), m.value, m.time_boot_ms) for m in (err, cmd)] == [("ERR_M", 0.5, 2500),
                                                                              ("CMD_M", 3.5, 2500)]
    assert (target.z, target.time_boot_ms) == (3.5, 2500) and target.vz == pytest.approx(-0.1, rel=F32)
    bare = mm.telemetry_msgs(2.5, 4.0, 0.0, 0.0, 0.0, 0.0, {}, None)
    assert [m.get_type() for m in bare][-1] == "VFR_HUD" and len(bare) == 6


# --- STATUSTEXT ---------------------------------------------------------------------------------

def test_statustext_of_exactly_50_bytes_is_one_frame_and_51_are_two():
    """char[50] holds 50 bytes: a 50-byte text is one frame (id 0, chunk 0); 51 bytes need two chunks, and a
    sender without an id of its own numbers them id 1."""
    (one,) = mm.statustext_msgs("x" * 50)
    assert (one.severity, one.id, one.chunk_seq) == (mav.MAV_SEVERITY_INFO, 0, 0)
    two = mm.statustext_msgs("x" * 51)
    assert [(m.id, m.chunk_seq) for m in two] == [(1, 0), (1, 1)]
    assert [m.severity for m in mm.statustext_msgs("x" * 60, "error")] == [mav.MAV_SEVERITY_ERROR] * 2


def test_statustext_unknown_severity_is_info():
    """A severity name the mapping does not know goes out as INFO, not as nothing."""
    (m,) = wire(mm.statustext_msgs("hello", "shout"))
    assert m.severity == mav.MAV_SEVERITY_INFO


def test_statustext_replaces_what_utf8_cannot_carry():
    """A lone surrogate cannot be UTF-8 encoded: it goes out as '?' instead of failing the send."""
    (m,) = mm.statustext_msgs("depth \ud800 m")
    assert mm.text_of(m) == "depth ? m"


def test_text_of_reads_names_and_strips_only_trailing_nuls():
    """text_of reads a NAMED_VALUE_FLOAT's name too; NUL padding is stripped at the end only; bytes that are
    not UTF-8 become U+FFFD."""
    nv = mav.MAVLink_named_value_float_message(0, b"UCOMP", 0.1)
    assert mm.text_of(nv) == "UCOMP"
    nv.name = b"\x00AB\xff\x00\x00"
    assert mm.text_of(nv) == "\x00AB\ufffd"
    nv.name = "XCOM1X\x00"
    assert mm.text_of(nv) == "XCOM1X"


def test_param_value_fields_and_param_id():
    """PARAM_VALUE: the name, the value as REAL32, count and index; param_id reads the name back without NULs."""
    (pv,) = wire([mm.param_value_msg("SMC_GAIN", 1, 3, 26)])
    assert mm.param_id(pv) == "SMC_GAIN" and pv.param_value == 1.0
    assert (pv.param_type, pv.param_count, pv.param_index) == (mav.MAV_PARAM_TYPE_REAL32, 26, 3)
    pv.param_id = b"ES_GATE_M\x00\x00\xff"
    assert mm.param_id(pv) == "ES_GATE_M\x00\x00\ufffd"
    pv.param_id = b"ES_GATE_M\x00\x00"
    assert mm.param_id(pv) == "ES_GATE_M"
    pv.param_id = "DEPTH_MAX\x00"  # only NULs are padding: a name may end in any character
    assert mm.param_id(pv) == "DEPTH_MAX"


def test_assembler_reads_a_text_that_keeps_no_raw_field():
    """A STATUSTEXT without pymavlink's raw field (another library's object) is read from ``text``."""
    (m,) = wire(mm.statustext_msgs("handoff at 40 s"))
    del m._text_raw
    (st,) = mm.StatusTextAssembler().add(m)
    assert st.text == "handoff at 40 s" and st.complete is True


def test_chunk_ends_at_its_first_nul():
    """A chunk's text ends at its first NUL (char[50] is NUL-terminated when shorter), and a full 50-byte field
    holding a NUL is the last chunk of its text."""
    (m,) = wire(mm.statustext_msgs("x" * 51, "info", 3))[:1]
    m._text_raw = b"ab\x00cd\x00"
    (st,) = mm.StatusTextAssembler().add(m)
    assert st.text == "ab" and st.complete is True
    m._text_raw = b"ab\x00" + b"c" * 47
    (st,) = mm.StatusTextAssembler().add(m)
    assert st.text == "ab" and st.complete is True


def test_chunk_bytes_that_are_not_utf8_become_replacement_characters():
    """Broken UTF-8 in a single-frame text or in a chunked text is shown as U+FFFD, not an exception."""
    (single,) = wire(mm.statustext_msgs("abc"))
    single._text_raw = b"a\xffc"
    assert mm.StatusTextAssembler().add(single)[0].text == "a\ufffdc"
    (chunk,) = wire(mm.statustext_msgs("x" * 51, "info", 4))[1:]
    chunk.chunk_seq = 0
    chunk._text_raw = b"b\xfe"
    assert mm.StatusTextAssembler().add(chunk)[0].text == "b\ufffd"


def test_chunk_0_again_flushes_the_text_in_progress():
    """Chunk 0 of the same id again means a new text: the unfinished one is handed out, marked incomplete."""
    first = wire(mm.statustext_msgs("a" * 60, "info", 5))
    asm = mm.StatusTextAssembler()
    assert asm.add(first[0]) == []
    (flushed,) = asm.add(first[0])
    assert flushed.text == "a" * 50 + mm.LOST_CHUNK_MARK.rstrip() and flushed.complete is False
    (whole,) = asm.add(first[1])
    assert whole.text == "a" * 60 and whole.complete is True


def test_another_id_mid_text_flushes_and_marks_the_lost_start():
    """A chunk 1 of another id while a text is in progress: the old text is flushed incomplete, and the new
    one starts with the lost-chunk mark, also incomplete."""
    a = wire(mm.statustext_msgs("a" * 60, "info", 5))
    b = wire(mm.statustext_msgs("b" * 60, "info", 6))
    asm = mm.StatusTextAssembler()
    asm.add(a[0])
    out = asm.add(b[1])
    assert [(t.text, t.complete) for t in out] == [("a" * 50 + " ...", False), ("... " + "b" * 10, False)]
    assert out[1].complete is False


def test_robust_parsing_turns_a_corrupted_frame_into_a_bad_data_object():
    """A frame with a broken CRC comes out as a bad-data object (is_bad) instead of an exception."""
    raw = bytearray(mm.heartbeat_other(mav.MAV_TYPE_GCS).pack(mm.new_mav(1, 1)))
    raw[-3] ^= 0xFF  # a payload byte: the CRC no longer matches
    got = mm.new_mav(2, 2).parse_buffer(bytes(raw))
    assert got is not None and len(got) == 1 and mm.is_bad(got[0])
    assert not mm.is_bad(wire([mm.heartbeat_other(mav.MAV_TYPE_GCS)])[0])


# --- mission items ------------------------------------------------------------------------------

def test_mission_item_int_fields():
    """MISSION_ITEM_INT: LOCAL_NED, current only for item 0, autocontinue; hold_depth p1 = duration, z = depth;
    track_cage p1 = 1 (guided on), p2 = duration; surface p1 = duration; unused params, x, y zero."""
    hold, track, surface = wire([mm.mission_item_msg(1, 2, 0, "hold_depth", 40.0, 3.0),
                                 mm.mission_item_msg(1, 2, 1, "track_cage", 30.0, 5.0),
                                 mm.mission_item_msg(1, 2, 2, "surface", 5.0, 5.0)])
    for seq, m in enumerate((hold, track, surface)):
        assert (m.target_system, m.target_component, m.seq) == (1, 2, seq)
        assert m.frame == mav.MAV_FRAME_LOCAL_NED and m.autocontinue == 1
        assert m.current == (1 if seq == 0 else 0)
        assert (m.param3, m.param4, m.x, m.y) == (0.0, 0.0, 0, 0)
        assert m.mission_type == mav.MAV_MISSION_TYPE_MISSION
    assert (hold.command, hold.param1, hold.param2, hold.z) == (mav.MAV_CMD_NAV_LOITER_TIME, 40.0, 0.0, 3.0)
    assert (track.command, track.param1, track.param2, track.z) == (mav.MAV_CMD_NAV_GUIDED_ENABLE, 1.0, 30.0, 0.0)
    assert (surface.command, surface.param1, surface.param2, surface.z) == (mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, 5.0,
                                                                           0.0, 0.0)
    assert mm.mission_item_fields(track) == ("track_cage", 30.0, 0.0)


def test_mission_item_fields_ignore_z_except_for_hold_depth():
    """Only hold_depth reads z; a track_cage item whose z is set still has no depth."""
    m = mm.mission_item_msg(1, 1, 0, "track_cage", 10.0, 0.0)
    m.z = 7.0
    assert mm.mission_item_fields(m) == ("track_cage", 10.0, 0.0)


def test_mission_item_with_negative_or_nan_duration_refused():
    """A negative duration and a NaN one are refused with the value in the reason."""
    for bad in (-1.0, math.nan):
        m = mm.mission_item_msg(1, 1, 0, "hold_depth", 1.0, 3.0)
        m.param1 = bad
        with pytest.raises(CagetrackError) as info:
            mm.mission_item_fields(m)
        assert str(info.value) == f"mission item duration {bad} must be finite and >= 0"


def test_unsupported_mission_command_lists_the_known_ones():
    """A MAV_CMD the vehicle does not fly is refused with the three it does."""
    m = mm.mission_item_msg(1, 1, 0, "hold_depth", 1.0, 3.0)
    m.command = mav.MAV_CMD_NAV_WAYPOINT
    with pytest.raises(CagetrackError) as info:
        mm.mission_item_fields(m)
    assert str(info.value) == "mission command 16 not supported; known: 19 (hold_depth), 92 (track_cage), 20 (surface)"
