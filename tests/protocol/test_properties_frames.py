"""Property-based tests of the MAVLink boundary: the link's frame parser and the decoders of cagetrack.messages.

Every frame is built with pymavlink's own encoder (``messages.*_msg`` or the dialect's message classes, packed by
:func:`messages.new_mav`) and read back through a :class:`cagetrack.link.Link`, as a node receives it.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError, NonFiniteInputError, OutOfRangeError
from cagetrack.link import Inbox, Link
from cagetrack.messages import mav

#: A shared, loaded machine: no timing in pass/fail, few enough examples to stay well under 10 s per test.
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

FLOAT32_MAX = float(np.finfo(np.float32).max)
MAGIC = (mav.PROTOCOL_MARKER_V1, mav.PROTOCOL_MARKER_V2)

#: Any float32 a field can carry on the wire, NaN and the infinities included.
any_f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
#: A finite float32 that survives float32 rounding unchanged.
finite_f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u8 = st.integers(0, 2**8 - 1)
u16 = st.integers(0, 2**16 - 1)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)


def f32(x: float) -> float:
    """``x`` rounded to float32, as the wire carries it."""
    return float(np.float32(x))


def wire(*msgs: mav.MAVLink_message, sysid: int = 255, compid: int = 190) -> bytes:
    """The bytes of ``msgs`` as pymavlink's encoder writes them (one MAVLink 2 frame each)."""
    enc = mm.new_mav(sysid, compid)
    return b"".join(bytes(m.pack(enc)) for m in msgs)


def new_link() -> Link:
    """A link with no transport: datagrams go in through ``_deliver`` as a UDP or Zenoh reader would."""
    return Link("test", Inbox(), mm.VEHICLE_SYSID, mm.VEHICLE_COMPID)


def drain(link: Link) -> list:
    """Every message the link queued so far."""
    out = []
    while (r := link.inbox.get(0.0)) is not None:
        out.append(r.msg)
    return out


def through_link(data: bytes) -> list:
    """The messages one datagram turns into."""
    link = new_link()
    link._deliver(data)
    return drain(link)


def some_valid_frame() -> st.SearchStrategy[mav.MAVLink_message]:
    """A mix of the frames the nodes exchange, with ordinary values."""
    return st.one_of(
        st.builds(mm.setpoint_msg, st.integers(1, 255), finite_f32, finite_f32, st.floats(0, 4e6)),
        st.builds(mm.actuator_msg, u64, st.floats(-1, 1, width=32)),
        st.builds(mm.param_value_msg, st.sampled_from(["PLANES_LIM_RAD", "SMC_PHI", "A"]), finite_f32,
                  u16, u16),
        st.builds(mm.heartbeat_other, st.integers(0, 40)),
    )


def same_message(a: mav.MAVLink_message, b: mav.MAVLink_message) -> bool:
    """Same type and field values (compared by repr, so NaN fields compare equal)."""
    return repr(a.to_dict()) == repr(b.to_dict())


# --- the link's frame parser --------------------------------------------------------------

@FAST
@given(garbage=st.binary(max_size=300), frame=some_valid_frame())
def test_any_datagram_is_accounted_for_and_never_poisons_the_next(garbage: bytes, frame: mav.MAVLink_message):
    """Any bytes fed to the link: no exception escapes, every byte is in a good frame queued or a bad frame
    counted by kind (bad frames never reach the queue), and a valid frame in the next datagram is still decoded."""
    link = new_link()
    good = link._deliver(garbage)
    msgs = drain(link)
    assert not any(mm.is_bad(m) for m in msgs)
    assert sum(len(m.get_msgbuf()) for m in msgs) + link.bad_bytes == len(garbage)
    assert good == link.rx_frames == len(msgs)
    assert link.bad_frames == sum(link.bad_by_kind.values())
    assert link._deliver(wire(frame)) == 1
    (after,) = drain(link)
    assert same_message(after, frame)


def pymavlink_frames(data: bytes) -> tuple[list, int]:
    """(good messages, bad frames) of one datagram as pymavlink's own robust parser reads it (bytes left in its
    buffer at the end are one truncated frame)."""
    p = mm.new_mav(mm.VEHICLE_SYSID, mm.VEHICLE_COMPID)
    msgs = p.parse_buffer(data) or []
    return [m for m in msgs if not mm.is_bad(m)], sum(mm.is_bad(m) for m in msgs) + (p.buf_len() > 0)


@FAST
@given(parts=st.lists(st.one_of(st.binary(max_size=40), some_valid_frame().map(lambda f: wire(f)),
                                some_valid_frame().map(lambda f: bytes(wire(f))[:-1] + b"\x00")),
                      max_size=6))
def test_the_links_framing_reads_what_pymavlink_reads(parts: list):
    """Random mixes of garbage, valid frames and bad-CRC frames: the link decodes exactly the frames pymavlink's
    robust parser decodes, and counts a bad frame wherever pymavlink yields bad data (a truncated tail included)."""
    data = b"".join(parts)
    link = new_link()
    link._deliver(data)
    ours = drain(link)
    theirs, bad = pymavlink_frames(data)
    assert [m.get_msgbuf() for m in ours] == [m.get_msgbuf() for m in theirs]
    assert link.bad_frames == bad


@FAST
@given(garbage=st.binary(max_size=200).filter(lambda b: not set(b) & set(MAGIC)),
       frames=st.lists(some_valid_frame(), min_size=1, max_size=4))
def test_valid_frames_after_garbage_in_the_same_datagram_are_decoded(garbage: bytes, frames: list):
    """Garbage without a MAVLink start byte, then valid frames in the same datagram: every frame decodes, in order.

    (Garbage holding a start byte can swallow the frame after it as its own body, as in every MAVLink parser:
    that frame is lost, the next datagram is not, see the test above.)
    """
    link = new_link()
    link._deliver(garbage + wire(*frames))
    good = drain(link)
    assert len(good) == len(frames)
    assert all(same_message(a, b) for a, b in zip(good, frames, strict=True))
    assert link.bad_bytes == len(garbage)
    assert link.bad_by_kind["bad_prefix"] == (1 if garbage else 0)


@FAST
@given(frame=some_valid_frame(), data=st.data())
def test_a_truncated_or_bit_flipped_frame_is_counted_bad_never_decoded(frame: mav.MAVLink_message,
                                                                        data: st.DataObject):
    """A valid frame cut short or with any one bit flipped is never decoded as a good frame (CRC-16 catches every
    single-bit error) and its bytes are all counted as bad."""
    raw = bytearray(wire(frame))
    if data.draw(st.booleans(), label="truncate"):
        raw = raw[: data.draw(st.integers(0, len(raw) - 1), label="keep")]
    else:
        bit = data.draw(st.integers(0, 8 * len(raw) - 1), label="bit")
        raw[bit // 8] ^= 1 << (bit % 8)
    link = new_link()
    assert link._deliver(bytes(raw)) == 0
    assert drain(link) == []
    assert link.bad_bytes == len(raw)


# --- sensor steps (HIL) ---------------------------------------------------------------------

finite_state = st.fixed_dictionaries({
    "t_s": st.integers(0, 10**7).map(lambda n: n * 0.125),  # the 8 Hz step, up to ~14 days
    "depth_m": st.floats(-1e4, 1e4),
    "pitch_rad": st.floats(-math.pi + 1e-3, math.pi - 1e-3),
    "pitch_rate_rad_s": st.floats(-1e3, 1e3),
    "depth_rate_m_s": st.floats(-1e3, 1e3),
})


@FAST
@given(state=finite_state, seed=st.integers(0, 2**32 - 1))
def test_a_sensor_step_round_trips_in_any_frame_order(state: dict, seed: int):
    """A sensor step encoded with hil_sensor_msgs, sent in any order, joins into the sample it was made from
    (equal within float32), exactly once, when its last frame arrives."""
    frames = mm.hil_sensor_msgs(**state)
    random.Random(seed).shuffle(frames)
    msgs = through_link(wire(*frames))
    asm = mm.HilAssembler()
    results = [asm.add(m) for m in msgs]
    assert results[:-1] == [None, None]
    sample = results[-1]
    assert sample is not None
    assert sample.t_s == state["t_s"]
    assert sample.depth_m == f32(state["depth_m"])
    assert sample.pitch_rate_rad_s == f32(state["pitch_rate_rad_s"])
    assert sample.depth_rate_m_s == f32(state["depth_rate_m_s"])
    # pitch travels as a float32 quaternion: a few float32 steps of a half angle
    assert sample.pitch_rad == pytest.approx(state["pitch_rad"], abs=4e-7)


any_float = st.floats(allow_nan=True, allow_infinity=True)


@FAST
@given(encoder=st.sampled_from(["hil_sensor_msgs", "actuator_msg", "cage_sensor_msg"]), t_s=st.floats(0, 1e6),
       values=st.tuples(*[any_float] * 4))
def test_encoders_refuse_what_the_wire_cannot_carry_and_always_pack_what_they_accept(encoder: str, t_s: float,
                                                                                     values: tuple):
    """hil_sensor_msgs, actuator_msg, cage_sensor_msg for any float values: NonFiniteInputError for a non-finite
    one, OutOfRangeError only for one beyond float32 (times the unit scaling) or, for the planes, beyond the
    actuator's full scale, otherwise frames that pymavlink packs and the link reads back (never a struct or
    overflow error in a node's send)."""
    n_values = {"hil_sensor_msgs": 4, "actuator_msg": 1, "cage_sensor_msg": 2}[encoder]
    values = values[:n_values]
    stamp = mm.us(t_s) if encoder == "actuator_msg" else t_s
    try:
        frames = getattr(mm, encoder)(stamp, *values)
    except NonFiniteInputError:
        assert not all(math.isfinite(v) for v in values)
        return
    except OutOfRangeError:
        if encoder == "actuator_msg":  # the control is normalised to -1 .. 1 of the full scale
            assert abs(values[0]) > mm.PLANES_FULL_SCALE_RAD
        else:
            assert max(abs(v) for v in values) > FLOAT32_MAX / 200  # the pressure is ~100 hPa per metre of depth
        return
    frames = frames if isinstance(frames, list) else [frames]
    assert all(math.isfinite(v) for v in values)
    msgs = through_link(wire(*frames))
    assert len(msgs) == len(frames) and not any(mm.is_bad(m) for m in msgs)


hil_state_frame = st.builds(
    mav.MAVLink_hil_state_quaternion_message, u64, st.lists(any_f32, min_size=4, max_size=4), any_f32, any_f32,
    any_f32, i32, i32, i32, st.integers(-(2**15), 2**15 - 1), st.integers(-(2**15), 2**15 - 1),
    st.integers(-(2**15), 2**15 - 1), u16, u16, st.integers(-(2**15), 2**15 - 1),
    st.integers(-(2**15), 2**15 - 1), st.integers(-(2**15), 2**15 - 1))
hil_sensor_frame = st.builds(
    mav.MAVLink_hil_sensor_message, u64, *[any_f32] * 13, u32, u8)
speed_frame = st.builds(mav.MAVLink_vision_speed_estimate_message, u64, any_f32, any_f32, any_f32)


@st.composite
def sensor_steps(draw: st.DrawFn) -> list[mav.MAVLink_message]:
    """Frames of several sensor steps (any field values, stamps 0..9, some frames missing), shuffled together with
    other frames."""
    frames = []
    for stamp in draw(st.lists(st.integers(0, 9), max_size=8)):
        for kind, strategy in (("HIL_STATE_QUATERNION", hil_state_frame), ("HIL_SENSOR", hil_sensor_frame),
                               ("VISION_SPEED_ESTIMATE", speed_frame)):
            if draw(st.integers(0, 5)):  # 1 in 6 lost
                m = draw(strategy)
                setattr(m, "usec" if kind == "VISION_SPEED_ESTIMATE" else "time_usec", stamp)
                frames.append(m)
    frames += draw(st.lists(some_valid_frame(), max_size=3))
    return draw(st.permutations(frames))


@FAST
@given(frames=sensor_steps())
def test_hil_assembler_on_any_frames_gives_finite_samples_or_domain_errors(frames: list):
    """Any frames of sensor steps, with any field values, in any order, some lost, mixed with other frames: each
    HilAssembler.add() returns None, a sample whose values are all finite and whose time is the frame's stamp, or
    raises a CagetrackError; nothing else, and it keeps at most ``keep`` frames of each kind."""
    asm = mm.HilAssembler(keep=4)
    for m in through_link(wire(*frames)):
        try:
            sample = asm.add(m)
        except CagetrackError:
            continue
        if sample is not None:
            assert m.get_type() in mm.HIL_STEP_MESSAGES
            assert sample.time_usec == mm.stamp_us(m)
            assert all(math.isfinite(v) for v in (sample.t_s, sample.depth_m, sample.pitch_rad,
                                                   sample.pitch_rate_rad_s, sample.depth_rate_m_s))
        assert all(len(book) <= 4 for book in asm._books.values())


@FAST
@given(state=finite_state, field=st.sampled_from(["pressure_alt", "ygyro", "z", "q0", "q2"]),
       bad=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_a_non_finite_sensor_value_is_refused(state: dict, field: str, bad: float):
    """A sensor step with any one used value NaN or infinite on the wire is refused with NonFiniteInputError."""
    state_msg, speed, sensor = mm.hil_sensor_msgs(**state)
    if field in ("q0", "q2"):
        q = list(state_msg.attitude_quaternion)
        q[int(field[1])] = bad
        state_msg.attitude_quaternion = q
    else:
        setattr(speed if field == "z" else sensor, field, bad)
    asm = mm.HilAssembler()
    *first, last = through_link(wire(state_msg, speed, sensor))
    assert [asm.add(m) for m in first] == [None, None]
    with pytest.raises(NonFiniteInputError):
        asm.add(last)


# --- the planes (HIL_ACTUATOR_CONTROLS) ------------------------------------------------------

@FAST
@given(time_usec=u64, planes=finite_f32)
def test_actuator_round_trips(time_usec: int, planes: float):
    """actuator_msg then decode_actuator through the wire gives back the time exactly and the planes as float32,
    for planes within the full scale (MAVLink's controls are -1 .. 1); beyond it the encoder refuses."""
    if abs(planes) > mm.PLANES_FULL_SCALE_RAD:
        with pytest.raises(OutOfRangeError):
            mm.actuator_msg(time_usec, planes)
        return
    (msg,) = through_link(wire(mm.actuator_msg(time_usec, planes)))
    assert mm.decode_actuator(msg) == (time_usec, planes)


@FAST
@given(time_usec=u64, planes=st.one_of(st.sampled_from([math.nan, math.inf, -math.inf]), any_f32),
       others=st.lists(any_f32, min_size=15, max_size=15), mode=u8, flags=u64)
def test_decode_actuator_on_any_frame_is_finite_or_refused(time_usec: int, planes: float, others: list, mode: int,
                                                           flags: int):
    """Any HIL_ACTUATOR_CONTROLS: decode_actuator gives a finite planes angle for a control in -1 .. 1, raises
    NonFiniteInputError for a non-finite one and OutOfRangeError beyond -1 .. 1."""
    controls = [planes, *others]
    (msg,) = through_link(wire(mav.MAVLink_hil_actuator_controls_message(time_usec, controls, mode, flags)))
    if not math.isfinite(controls[0]):
        with pytest.raises(NonFiniteInputError):
            mm.decode_actuator(msg)
    elif abs(controls[0]) > 1.0:
        with pytest.raises(OutOfRangeError):
            mm.decode_actuator(msg)
    else:
        assert mm.decode_actuator(msg) == (time_usec, controls[0] * mm.PLANES_FULL_SCALE_RAD)


# --- setpoints (SET_POSITION_TARGET_LOCAL_NED) ------------------------------------------------

@FAST
@given(time_boot_ms=u32, target=u8, comp=u8, frame=st.one_of(st.just(mav.MAV_FRAME_LOCAL_NED), u8),
       type_mask=st.one_of(st.just(mm.SETPOINT_TYPE_MASK),
                           st.just(mm.SETPOINT_TYPE_MASK | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE), u16),
       pos=st.lists(any_f32, min_size=11, max_size=11))
def test_decode_setpoint_on_any_fields(time_boot_ms: int, target: int, comp: int, frame: int, type_mask: int,
                                       pos: list):
    """Any SET_POSITION_TARGET_LOCAL_NED: a frame in MAV_FRAME_LOCAL_NED whose type_mask uses z, with z finite and
    vz finite (or ignored), decodes to a Setpoint of the same depth, rate (0 when ignored) and stamp; anything
    else raises a CagetrackError."""
    x, y, z, vx, vy, vz, *rest = pos
    msg_out = mav.MAVLink_set_position_target_local_ned_message(time_boot_ms, target, comp, frame, type_mask,
                                                                x, y, z, vx, vy, vz, *rest)
    (msg,) = through_link(wire(msg_out))
    vz_ignored = bool(type_mask & mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
    ok = (frame == mav.MAV_FRAME_LOCAL_NED and not type_mask & mav.POSITION_TARGET_TYPEMASK_Z_IGNORE
          and math.isfinite(z) and (vz_ignored or math.isfinite(vz)))
    if ok:
        assert mm.decode_setpoint(msg) == mm.Setpoint(z, 0.0 if vz_ignored else vz, time_boot_ms / 1e3)
    else:
        with pytest.raises(CagetrackError):
            mm.decode_setpoint(msg)


@FAST
@given(depth=finite_f32, rate=finite_f32, stamp_s=st.one_of(st.integers(0, 2**32 - 1).map(lambda n: n / 1e3),
                                                          st.floats(0, (2**32 - 1) / 1e3)))
def test_setpoint_round_trips(depth: float, rate: float, stamp_s: float):
    """setpoint_msg then decode_setpoint through the wire gives back depth and rate (float32) and the stamp to the
    nearest millisecond (time_boot_ms)."""
    (msg,) = through_link(wire(mm.setpoint_msg(1, depth, rate, stamp_s)))
    sp = mm.decode_setpoint(msg)
    assert (sp.depth_m, sp.rate_m_s) == (depth, rate)
    assert abs(sp.stamp_s - stamp_s) <= 0.5e-3 * (1 + 1e-9)


@FAST
@given(time_boot_ms=u32, z=any_f32, vz=any_f32, rest=st.lists(any_f32, min_size=4, max_size=4))
def test_decode_setpoint_of_a_cage_position_is_finite_or_refused(time_boot_ms: int, z: float, vz: float,
                                                                 rest: list):
    """Any LOCAL_POSITION_NED (the cage sensor): a Setpoint of its z, vz and time when both are finite, else a
    NonFiniteInputError."""
    x, y, vx, vy = rest
    (msg,) = through_link(wire(mav.MAVLink_local_position_ned_message(time_boot_ms, x, y, z, vx, vy, vz)))
    if math.isfinite(z) and math.isfinite(vz):
        assert mm.decode_setpoint(msg) == mm.Setpoint(z, vz, time_boot_ms / 1e3)
    else:
        with pytest.raises(NonFiniteInputError):
            mm.decode_setpoint(msg)


# --- names: PARAM_* param_id, NAMED_VALUE_FLOAT / STATUSTEXT text ------------------------------

ascii_name = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), min_size=1, max_size=16)


@FAST
@given(name=ascii_name, value=finite_f32, index=u16, count=u16)
def test_param_value_round_trips(name: str, value: float, index: int, count: int):
    """param_value_msg then param_id through the wire gives back any printable name of 1..16 chars and the value."""
    (msg,) = through_link(wire(mm.param_value_msg(name, value, index, count)))
    assert mm.param_id(msg) == name
    assert msg.param_value == value


@FAST
@given(raw=st.binary(max_size=16), value=any_f32)
def test_param_id_of_any_bytes_is_the_c_string(raw: bytes, value: float):
    """Any 16-byte param_id: param_id() is a str of at most 16 chars, the bytes up to the first NUL (MAVLink's
    char[16] is NUL-terminated when shorter), without an exception."""
    out = mav.MAVLink_param_set_message(1, 1, raw, value, mav.MAV_PARAM_TYPE_REAL32)
    (msg,) = through_link(wire(out))
    for m in (out, msg):  # as built (the in-process path) and as received
        name = mm.param_id(m)
        assert isinstance(name, str) and len(name) <= 16
        assert name == raw.split(b"\x00", 1)[0].decode("ascii", "replace")


@FAST
@given(raw=st.binary(max_size=50), severity=st.integers(0, 7), name=st.binary(max_size=10))
def test_text_of_any_bytes_is_a_str(raw: bytes, severity: int, name: bytes):
    """Any STATUSTEXT text or NAMED_VALUE_FLOAT name: text_of() returns a str without trailing NULs, no exception."""
    for out in (mav.MAVLink_statustext_message(severity, raw, 0, 0),
                mav.MAVLink_named_value_float_message(0, name, 1.0)):
        (msg,) = through_link(wire(out))
        text = mm.text_of(msg)
        assert isinstance(text, str) and not text.endswith("\x00")
        assert len(text) <= 50


# --- mission items (MISSION_ITEM_INT) ---------------------------------------------------------

mission_cmd = st.one_of(st.sampled_from(sorted(mm.MISSION_KINDS)), u16)


@FAST
@given(cmd=mission_cmd, frame=st.one_of(st.just(mav.MAV_FRAME_LOCAL_NED), u8),
       params=st.lists(any_f32, min_size=4, max_size=4), x=i32, y=i32, z=any_f32, seq=u16)
def test_mission_item_fields_on_any_fields(cmd: int, frame: int, params: list, x: int, y: int, z: float, seq: int):
    """Any MISSION_ITEM_INT: mission_item_fields gives a finite-depth (kind, duration, depth) that makes a valid
    MissionItem, or raises a CagetrackError; an item not in MAV_FRAME_LOCAL_NED is refused (its z is not a depth)."""
    from cagetrack.mission import MissionItem

    out = mav.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, *params, x, y, z,
                                               mav.MAV_MISSION_TYPE_MISSION)
    (msg,) = through_link(wire(out))
    try:
        kind, dur, depth = mm.mission_item_fields(msg)
    except CagetrackError:
        return
    assert frame == mav.MAV_FRAME_LOCAL_NED
    assert cmd == mm.MISSION_CMDS[kind]
    assert math.isfinite(depth)
    item = MissionItem(kind, dur, depth)
    assert item.duration_s > 0


@FAST
@given(kind=st.sampled_from(sorted(mm.MISSION_CMDS)), seq=u16,
       dur=st.one_of(st.just(math.inf), st.floats(width=32, min_value=0.0, exclude_min=True, allow_infinity=False)),
       depth=finite_f32)
def test_mission_item_round_trips(kind: str, seq: int, dur: float, depth: float):
    """Any valid MissionItem sent with mission_item_msg decodes to the same item (float32 values, inf kept)."""
    from cagetrack.mission import MissionItem

    item = MissionItem(kind, dur, depth)
    (msg,) = through_link(wire(mm.mission_item_msg(1, 1, seq, item.kind, item.duration_s, item.depth_m)))
    back = MissionItem(*mm.mission_item_fields(msg))
    assert back == MissionItem(kind, dur, depth if kind == "hold_depth" else 0.0)

