"""What third-party ground stations (MAVProxy, QGroundControl) expect of a vehicle, over a real agent process."""

from __future__ import annotations

import struct
import time

import pytest
from pymavlink import mavftp_op, mavutil

from cagetrack import messages as mm
from tests.protocol.conftest import recv

mav = mavutil.mavlink
GCS_SYSID, GCS_COMPID = 255, 190  # the mavutil_ground fixture's source ids


def _texts(m, within_s: float, cond=lambda t: True) -> list[str]:
    """Every STATUSTEXT for which ``cond`` holds in the next ``within_s`` seconds."""
    got = []
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        st = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if st is not None and cond(st.text):
            got.append(st.text)
    return got


def _up(m):
    """Wait for the vehicle in AUTO (the sea-trial start) and the mission's first item reported."""
    assert m.wait_heartbeat(timeout=30) is not None
    assert recv(m, "HEARTBEAT", 30, lambda h: h.get_srcSystem() == 1 and mavutil.mode_string_v10(h) == "AUTO")


def _do_set_mode(m, custom_mode: int, confirmation: int = 0) -> None:
    m.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, confirmation,
                            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, 0, 0, 0, 0, 0)


def _set_mode_twice(m, custom_mode: int) -> tuple[list, list[str]]:
    """DO_SET_MODE with confirmation 0 then 1 (a retransmission): the ACKs and STATUSTEXTs that came back."""
    acks, texts = [], []
    for confirmation in (0, 1):
        _do_set_mode(m, custom_mode, confirmation)
        end = time.monotonic() + 3.0  # both kinds collected together: a re-entry's text comes before its ACK
        while time.monotonic() < end:
            msg = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
            if msg is not None and msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
            elif msg is not None and msg.command == mav.MAV_CMD_DO_SET_MODE:
                acks.append(msg)
    return acks, texts


@pytest.mark.timeout(120)
def test_same_mode_request_is_accepted_without_reentry(mavutil_ground):
    """AUTO, then GUIDED, asked for while active (twice, as a retransmission) is ACCEPTED to us, not re-entered."""
    m, system = mavutil_ground
    _up(m)
    acks, texts = _set_mode_twice(m, 3)
    assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED] * 2
    assert all((a.target_system, a.target_component) == (GCS_SYSID, GCS_COMPID) for a in acks)
    # a re-entry would say "mode mission -> mission" and restart the mission at item 0
    assert [t for t in texts if t.startswith("mode ") or t.startswith("mission item 0")] == []
    # GUIDED (cage tracking, needs one cage setpoint) re-sent: a re-entry would reset the compensator
    m.mav.send(mm.setpoint_msg(1, 3.0, 0.0, 0.001))
    _do_set_mode(m, 4)
    assert recv(m, "HEARTBEAT", 20, lambda h: h.get_srcSystem() == 1 and mavutil.mode_string_v10(h) == "GUIDED")
    acks, texts = _set_mode_twice(m, 4)
    assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED] * 2
    assert [t for t in texts if t.startswith("mode ")] == []
    # a real change is still made and acknowledged to the sender
    _do_set_mode(m, 2)
    ack = recv(m, "COMMAND_ACK", 20, lambda a: a.command == mav.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED and ack.target_system == GCS_SYSID
    assert recv(m, "HEARTBEAT", 20, lambda h: h.get_srcSystem() == 1 and mavutil.mode_string_v10(h) == "ALT_HOLD")
    assert system.alive("agent")


@pytest.mark.timeout(120)
def test_polled_unsupported_command_acked_without_text_flood(mavutil_ground):
    """Ten GET_HOME_POSITION requests are each ACKed UNSUPPORTED to the sender, with at most one STATUSTEXT."""
    m, _ = mavutil_ground
    _up(m)
    acks = []
    texts = []
    for _ in range(10):
        m.mav.command_long_send(1, 1, mav.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
        end = time.monotonic() + 10.0  # a guard: the loop ends once the ACK is in
        while time.monotonic() < end:
            msg = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
            elif msg.command == mav.MAV_CMD_GET_HOME_POSITION:
                acks.append(msg)
                break
    texts += _texts(m, 1.0)
    assert len(acks) == 10
    assert all(a.result == mav.MAV_RESULT_UNSUPPORTED and a.target_system == GCS_SYSID for a in acks)
    assert len([t for t in texts if "not supported" in t]) <= 1


@pytest.mark.timeout(120)
def test_ftp_request_gets_a_nak(mavutil_ground):
    """An FTP OpenFileRO of MAVProxy's parameter file is answered at once with a NAK FileNotFound."""
    m, _ = mavutil_ground
    _up(m)
    path = b"@PARAM/param.pck"
    req = mavftp_op.FTP_OP(7, 0, mavftp_op.OP_OpenFileRO, len(path), 0, 0, 0, bytearray(path))
    m.mav.file_transfer_protocol_send(0, 1, 1, bytes(req.pack()).ljust(251, b"\0"))
    reply = recv(m, "FILE_TRANSFER_PROTOCOL", 10)
    assert reply is not None and reply.target_system == GCS_SYSID
    seq, _session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(reply.payload))
    assert (seq, opcode, size, req_opcode) == (8, mavftp_op.OP_Nack, 1, mavftp_op.OP_OpenFileRO)
    assert reply.payload[12] == 10  # FtpError.FileNotFound


@pytest.mark.timeout(120)
def test_param_set_int32_bytewise_and_unknown_names(mavutil_ground):
    """SMC_ETA = 3 sent as INT32 (byte-wise) reads back 3.0; unknown names get PARAM_ERROR and no PARAM_VALUE."""
    m, _ = mavutil_ground
    _up(m)
    bytewise = struct.unpack("<f", struct.pack("<i", 3))[0]
    m.mav.param_set_send(1, 1, b"SMC_ETA", bytewise, mav.MAV_PARAM_TYPE_INT32)
    p = recv(m, "PARAM_VALUE", 20, lambda p: p.param_id == "SMC_ETA")
    assert p is not None and p.param_value == pytest.approx(3.0)
    m.mav.param_request_read_send(1, 1, b"SMC_ETA", -1)
    p = recv(m, "PARAM_VALUE", 20, lambda p: p.param_id == "SMC_ETA")
    assert p is not None and p.param_value == pytest.approx(3.0)

    m.mav.param_set_send(1, 1, b"SMC_ETA", 1.0, mav.MAV_PARAM_TYPE_INT64)  # does not fit the float field
    st = recv(m, "STATUSTEXT", 20, lambda s: "SMC_ETA refused" in s.text)
    assert st is not None and "param_type" in st.text

    for send in (lambda: m.mav.param_request_read_send(1, 1, b"NO_SUCH_P", -1),
                 lambda: m.mav.param_set_send(1, 1, b"NO_SUCH_P", 1.0, mav.MAV_PARAM_TYPE_REAL32)):
        send()
        seen = {}
        end = time.monotonic() + 5.0  # a guard: collects what comes back for the unknown name
        while time.monotonic() < end:
            msg = m.recv_match(type=["PARAM_ERROR", "PARAM_VALUE", "STATUSTEXT"], blocking=True, timeout=0.2)
            # the STATUSTEXT is chunked at 50 characters: its first chunk names the reason, not the name
            if msg is not None and ("unknown parameter" in getattr(msg, "text", "")
                                    or getattr(msg, "param_id", "") == "NO_SUCH_P"):
                seen.setdefault(msg.get_type(), msg)
        assert "PARAM_VALUE" not in seen, seen
        assert seen["PARAM_ERROR"].error == mav.MAV_PARAM_ERROR_DOES_NOT_EXIST
        assert seen["PARAM_ERROR"].target_system == GCS_SYSID
        assert "unknown parameter" in seen["STATUSTEXT"].text, seen


def _mission_start(m, first: float, last: float = 0) -> tuple:
    """MAV_CMD_MISSION_START: its ACK, the MISSION_CURRENT after it (None if none within 3 s) and the texts seen."""
    texts: list[str] = []
    m.mav.command_long_send(1, 1, mav.MAV_CMD_MISSION_START, 0, first, last, 0, 0, 0, 0, 0)
    ack = current = None
    end = time.monotonic() + 10.0  # a guard: the loop ends once the ACK and the MISSION_CURRENT are in
    while time.monotonic() < end and (ack is None or (ack.result == mav.MAV_RESULT_ACCEPTED and current is None)):
        msg = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT", "MISSION_CURRENT"], blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg.get_type() == "MISSION_CURRENT":
            current = msg if ack is not None else current
        elif msg.command == mav.MAV_CMD_MISSION_START:
            ack = msg
    return ack, current, texts


@pytest.mark.timeout(120)
def test_mission_start_restarts_the_mission_from_an_item(mavutil_ground):
    """In AUTO, MISSION_START from item 1 (cage tracking) is DENIED with the reason until a cage setpoint came, then
    ACCEPTED to us with MISSION_CURRENT 1; MISSION_START 0 restarts item 0; a missing item is DENIED."""
    m, system = mavutil_ground
    _up(m)
    ack, _, texts = _mission_start(m, 1)
    assert ack is not None and ack.result == mav.MAV_RESULT_DENIED and ack.target_system == GCS_SYSID
    assert "no cage-depth setpoint" in "".join(texts + _texts(m, 1.0)), texts  # chunked at 50 characters
    m.mav.send(mm.setpoint_msg(1, 3.0, 0.0, 0.001))
    ack, current, texts = _mission_start(m, 1)
    assert ack.result == mav.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (GCS_SYSID,
                                                                                                  GCS_COMPID)
    assert current is not None and (current.seq, current.total) == (1, 2)
    texts += _texts(m, 1.0)
    assert any(t.startswith("mode mission restarted") for t in texts), texts
    ack, current, texts = _mission_start(m, 0)
    assert ack.result == mav.MAV_RESULT_ACCEPTED and current is not None and current.seq == 0
    assert any(t.startswith("mission item 0: hold_depth") for t in texts + _texts(m, 1.0)), texts
    ack, _, texts = _mission_start(m, 5)
    assert ack.result == mav.MAV_RESULT_DENIED
    assert "mission item 5 does not exist" in "".join(texts + _texts(m, 1.0)), texts
    assert recv(m, "HEARTBEAT", 5, lambda h: h.get_srcSystem() == 1 and mavutil.mode_string_v10(h) == "AUTO")
    assert system.alive("agent")


@pytest.mark.timeout(120)
def test_param_set_breaking_a_rule_is_refused_with_the_kept_value(mavutil_ground):
    """PARAM_SET DEPTH_MIN_M 30 (above DEPTH_MAX_M 20) is answered PARAM_VALUE 0 (kept) and a STATUSTEXT naming
    both; a cage setpoint at 3 m is still taken (the vehicle enters GUIDED on it)."""
    m, _ = mavutil_ground
    _up(m)
    m.mav.param_set_send(1, 1, b"DEPTH_MIN_M", 30.0, mav.MAV_PARAM_TYPE_REAL32)
    p, texts = None, []
    end = time.monotonic() + 10.0  # a guard: the reason's text comes before the PARAM_VALUE
    while time.monotonic() < end and p is None:
        msg = m.recv_match(type=["PARAM_VALUE", "STATUSTEXT"], blocking=True, timeout=0.2)
        if msg is not None and msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg is not None and msg.param_id == "DEPTH_MIN_M":
            p = msg
    assert p is not None and p.param_value == 0.0
    said = "".join(texts)
    assert "DEPTH_MIN_M refused, kept 0" in said and "DEPTH_MIN_M 30 m must be below DEPTH_MAX_M 20 m" in said, said
    m.mav.send(mm.setpoint_msg(1, 3.0, 0.0, 0.001))
    _do_set_mode(m, 4)
    assert recv(m, "HEARTBEAT", 20, lambda h: h.get_srcSystem() == 1 and mavutil.mode_string_v10(h) == "GUIDED")
