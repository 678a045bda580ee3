"""MAVLink 2 signing (cagetrack.signing): the verify-first check, the key file, the timestamps on disk."""

from __future__ import annotations

import hashlib
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from cagetrack import signing as sg
from cagetrack.link import Inbox, Link

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))


def sender(key: bytes = KEY, link_id: int = 2, sysid: int = 255, compid: int = 190,
           timestamp: int | None = None) -> mavlink.MAVLink:
    """A pymavlink encoder signing as MAVLink 2 specifies (pymavlink's own sign_packet)."""
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.signing.secret_key = key
    m.signing.link_id = link_id
    m.signing.sign_outgoing = True
    m.signing.timestamp = sg.now_ticks() if timestamp is None else timestamp
    return m


def mode_cmd() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0)


def frame(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message | None = None, mavlink1: bool = False) -> bytes:
    return bytes((msg or mode_cmd()).pack(mav, force_mavlink1=mavlink1))


def forged_max_timestamp(link_id: int = 2) -> bytes:
    """A frame claiming the real sender's stream with the largest timestamp, signed with a key that is not the key."""
    return frame(sender(OTHER_KEY, link_id, timestamp=sg.MAX_TIMESTAMP))


def test_the_signature_is_the_spec_hmac_of_header_payload_crc_link_id_and_timestamp():
    """A frame verifies when its 6 signature bytes are sha256(key + header + payload + CRC + link id + timestamp)."""
    now = sg.now_ticks()
    f = bytearray(frame(sender(timestamp=now)))
    assert f[2] & mavlink.MAVLINK_IFLAG_SIGNED
    link_id, ts = f[-13], int.from_bytes(f[-12:-6], "little")
    assert (link_id, ts) == (2, now)
    assert f[-6:] == hashlib.sha256(KEY + bytes(f[:-6])).digest()[:6]
    assert sg.SigningState(KEY).check(f) is None


def test_unsigned_bad_signature_and_mavlink1_frames_are_refused():
    """With signing on, an unsigned frame, one signed with another key and a MAVLink 1 frame are each refused."""
    st = sg.SigningState(KEY)
    unsigned = frame(mavlink.MAVLink(None, 255, 190))
    assert st.check(unsigned)[0] == "unsigned"
    assert st.check(frame(sender(OTHER_KEY)))[0] == "bad_signature"
    tampered = bytearray(frame(sender()))
    tampered[-1] ^= 1
    assert st.check(tampered)[0] == "bad_signature"
    assert st.check(frame(mavlink.MAVLink(None, 255, 190), mavlink1=True))[0] == "mavlink1"
    assert st.check(frame(sender(), mavlink1=True))[0] == "mavlink1"  # pymavlink sends v1 unsigned
    assert st.refused == {"unsigned": 1, "bad_signature": 2, "replay": 0, "mavlink1": 2}
    assert st.streams == {}  # nothing that failed moved a stream


def test_radio_status_alone_is_accepted_unsigned():
    """RADIO_STATUS (a radio modem's, which holds no key) passes unsigned; an unsigned HEARTBEAT does not."""
    st = sg.SigningState(KEY)
    plain = mavlink.MAVLink(None, 51, 68)
    assert st.check(frame(plain, mavlink.MAVLink_radio_status_message(200, 190, 80, 70, 50, 0, 0))) is None
    assert st.check(frame(plain, mavlink.MAVLink_radio_status_message(200, 190, 80, 70, 50, 0, 0), True)) is None
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    assert st.check(frame(plain, hb))[0] == "unsigned"


def test_a_replayed_frame_is_refused_and_the_next_fresh_one_taken():
    """The same signed frame twice: the second is a replay; the sender's next frame (newer timestamp) is taken."""
    st = sg.SigningState(KEY)
    tx = sender()
    first = frame(tx)
    assert st.check(first) is None
    assert st.check(first)[0] == "replay"
    assert st.check(frame(tx)) is None


def test_a_new_stream_more_than_a_minute_in_the_past_is_refused():
    """A validly signed frame of a stream never heard, stamped over a minute behind this system's time, is refused."""
    st = sg.SigningState(KEY)
    old = frame(sender(link_id=7, timestamp=st.current() - sg.NEW_STREAM_WINDOW_TICKS - 1000))
    assert st.check(old)[0] == "replay"
    assert st.check(frame(sender(link_id=7))) is None


def test_a_forged_max_timestamp_frame_does_not_lock_the_real_sender_out():
    """A frame with timestamp 2^48-1 and a bad signature is refused and moves nothing: the real sender goes on."""
    st = sg.SigningState(KEY)
    real = sender()
    assert st.check(frame(real)) is None
    before = dict(st.streams)
    assert st.check(forged_max_timestamp())[0] == "bad_signature"
    assert st.streams == before
    assert st.current() < sg.MAX_TIMESTAMP
    assert st.check(frame(real)) is None  # the real ground station's next command


def test_pymavlink_own_check_is_locked_out_by_the_same_forged_frame():
    """Upstream behaviour, documented: pymavlink's check stores the timestamp before the signature, so after one
    forged max-timestamp frame it refuses every real frame of that stream (the reason for our own check)."""
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = KEY
    real = sender()
    assert rx.decode(bytearray(frame(real))).get_type() == "COMMAND_LONG"
    with pytest.raises(mavlink.MAVError, match="Invalid signature"):
        rx.decode(bytearray(forged_max_timestamp()))
    assert rx.signing.stream_timestamps[(2, 255, 190)] == sg.MAX_TIMESTAMP  # the forged frame moved the stream
    for _ in range(3):
        with pytest.raises(mavlink.MAVError, match="Invalid signature"):
            rx.decode(bytearray(frame(real)))  # the real sender, locked out


def test_the_signature_compare_is_constant_time(monkeypatch):
    """The received signature is compared with hmac.compare_digest against the one computed from the key."""
    calls = []
    real_compare = sg.hmac.compare_digest

    def spy(a, b):
        calls.append((bytes(a), bytes(b)))
        return real_compare(a, b)

    monkeypatch.setattr(sg.hmac, "compare_digest", spy)
    f = frame(sender())
    assert sg.SigningState(KEY).check(f) is None
    assert calls == [(hashlib.sha256(KEY + f[:-6]).digest()[:6], f[-6:])]


def test_timestamps_are_restored_above_the_stored_value_after_a_restart(tmp_path):
    """A node restarted from its state directory signs with timestamps above every one it sent before, and
    refuses a frame captured before the restart."""
    a = sg.SigningState(KEY, tmp_path, timestamp=sg.now_ticks() + 10**9)  # ahead of the wall clock: stored wins
    tx = mavlink.MAVLink(None, 1, 1)
    a.configure_tx(tx, 2)
    sent = [frame(tx) for _ in range(5)]
    last_sent = int.from_bytes(sent[-1][-12:-6], "little")
    captured = frame(sender(timestamp=a.current()))  # the ground station's frame, heard before the restart
    assert a.check(captured) is None
    a.save()
    stored = __import__("json").loads((tmp_path / sg.STATE_FILE).read_text())["timestamp"]
    assert stored >= last_sent
    b = sg.SigningState.load(tmp_path)
    assert b is not None and b.key == KEY
    assert b.current() > stored
    tx2 = mavlink.MAVLink(None, 1, 1)
    b.configure_tx(tx2, 2)
    assert int.from_bytes(frame(tx2)[-12:-6], "little") > last_sent
    assert b.check(captured)[0] == "replay"


def test_the_key_file_is_0600_never_overwritten_and_refused_when_others_may_read_it(tmp_path):
    """keygen writes mode 0600; an existing key is not overwritten; a world-readable or short key file is refused."""
    path = tmp_path / "k"
    sg.write_key_file(path, KEY)
    assert path.stat().st_mode & 0o777 == 0o600
    assert sg.read_key_file(path) == KEY
    with pytest.raises(sg.SigningError, match="exists"):
        sg.write_key_file(path, OTHER_KEY)
    path.chmod(0o644)
    with pytest.raises(sg.SigningError, match="readable by others"):
        sg.read_key_file(path)
    short = tmp_path / "short"
    short.write_text("abcd")
    short.chmod(0o600)
    with pytest.raises(sg.SigningError, match="holds 2 bytes"):
        sg.read_key_file(short)
    assert len(sg.generate_key()) == sg.KEY_LEN and sg.generate_key() != sg.generate_key()


class _Tlog:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write_frame(self, f: bytes) -> None:
        self.frames.append(bytes(f))


class _LoopLink(Link):
    def _transmit(self, data: bytes) -> None:
        self.wire = data


def test_a_signing_link_counts_refused_frames_per_kind_and_never_queues_them():
    """A link with signing on drops unsigned, forged and MAVLink 1 frames in its reader (counted), queues the good."""
    inbox = Inbox(("ground",))
    link = _LoopLink("ground", inbox, 1, 1)
    link.enable_signing(sg.SigningState(KEY), 2)
    plain = mavlink.MAVLink(None, 255, 190)
    good = frame(sender())
    n = link._deliver(frame(plain) + forged_max_timestamp() + frame(plain, mavlink1=True) + good)
    assert n == 1 and len(inbox) == 1
    assert {k: v for k, v in link.bad_by_kind.items() if v} == {"unsigned": 1, "bad_signature": 1, "mavlink1": 1}
    link.send(mode_cmd())
    assert link.wire[2] & mavlink.MAVLINK_IFLAG_SIGNED and link.wire[-13] == 2
    assert sg.SigningState(KEY).check(link.wire) is None


def test_setup_signing_is_never_written_to_the_tlog():
    """SETUP_SIGNING (its bytes are the key) is sent but not recorded, in or out; other frames are."""
    inbox = Inbox(("ground",))
    link = _LoopLink("ground", inbox, 255, 190)
    link.tlog = _Tlog()
    link.send(sg.setup_signing_msg(1, 1, KEY))
    assert KEY in link.wire  # it did go out, key in the clear (set up over a trusted link)
    link._deliver(link.wire)
    assert link.tlog.frames == []
    link.send(mode_cmd())
    assert len(link.tlog.frames) == 1


def test_setup_signing_all_zero_switches_off():
    """SETUP_SIGNING with a zero key and timestamp means "signing off"; any other carries the key."""
    off = mavlink.MAVLink_setup_signing_message(1, 1, [0] * 32, 0)
    assert sg.key_from_setup(off) is None
    assert sg.key_from_setup(sg.setup_signing_msg(1, 1, KEY)) == KEY
    assert struct.calcsize("<Q") == 8  # initial_timestamp is a uint64 (the 48-bit time fits)
