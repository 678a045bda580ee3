"""MAVLink 2 signing: the key file, the timestamps kept on disk, and the verify-first check.

MAVLink 2 signs a frame with a 13-byte block after the CRC: ``link_id`` (1 byte), a 48-bit
``timestamp`` in 10 us units since 2015-01-01 00:00 UTC, and the first 6 bytes of
``sha256(secret_key + header + payload + CRC + link_id + timestamp)``. A receiver keeps the
newest timestamp of each stream (sender system, component, link id) and refuses a frame not
newer than that (a replay).

pymavlink's own check (``MAVLink.check_signature``) stores the frame's timestamp as the
stream's *before* it compares the signature: one forged frame with the largest timestamp
(2^48 - 1) and any signature makes every later frame of that stream "old", locking the real
sender out until the receiver restarts. :meth:`SigningState.check` verifies the signature
first (``hmac.compare_digest``: the compare takes the same time wherever the bytes differ)
and only a frame that verifies moves a stream's timestamp. pymavlink still packs, parses and
signs outgoing frames (:meth:`SigningState.configure_tx` sets up a link's ``mav.signing``).

Refused, with signing on (:data:`REFUSAL_KINDS`): unsigned frames, frames whose signature does
not verify, replays (a timestamp not above the stream's, or a new stream more than a minute
behind this system's time, as the MAVLink spec asks) and MAVLink 1 frames (which cannot carry
a signature). :data:`EXEMPT` lists the messages let through unsigned: RADIO_STATUS only (a
radio modem injects it and holds no key; nothing here acts on it). HEARTBEAT is *not* exempt:
the vehicle's ground-link failsafe is fed by the ground station's heartbeats, and a forged one
would keep it quiet while the real station is gone.

On disk (a state directory per node, :class:`SigningState`): ``signing.key`` (the 32 key bytes as
64 hex digits, mode 0600; a key file readable by group or others is refused) and
``signing-timestamps.json`` (this system's timestamp and its streams'), written at least once a
minute (every :data:`SAVE_PERIOD_S`) and at exit; at boot the timestamp is restored above the
stored value (by :data:`RESTORE_MARGIN_TICKS`, and never behind the wall clock), so frames sent
after a restart are newer than any sent before it, and frames captured before it are refused.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import secrets
import struct
import threading
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from cagetrack.errors import CagetrackError

log = logging.getLogger("cagetrack.signing")

KEY_LEN = 32
#: MAVLink's signing epoch (2015-01-01 00:00 UTC) and unit (10 us).
EPOCH_2015_S = 1420070400
TICKS_PER_S = 100_000
MAX_TIMESTAMP = (1 << 48) - 1
#: A new stream is accepted only if its timestamp is at most this far behind this system's (the spec's minute).
NEW_STREAM_WINDOW_TICKS = 60 * TICKS_PER_S
#: The state file is written at least this often (the issue asks at least once a minute).
SAVE_PERIOD_S = 10.0
#: At boot the timestamp restarts this far above the stored one: more than it can have moved unsaved.
RESTORE_MARGIN_TICKS = int(2 * SAVE_PERIOD_S * TICKS_PER_S)
#: Streams remembered (only frames that verify create one: a key holder's; the newest kept).
MAX_STREAMS = 256
#: Message ids accepted unsigned with signing on.
EXEMPT = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
#: Why a frame was refused, as counted per link (see :data:`cagetrack.link.BAD_KINDS`).
REFUSAL_KINDS = ("unsigned", "bad_signature", "replay", "mavlink1")
#: Each link of a node signs as its own link id (one stream per link at the receiver).
LINK_IDS = {"hil": 1, "ground": 2, "cage": 3, "control": 4, "operator": 5}
KEY_FILE = "signing.key"
STATE_FILE = "signing-timestamps.json"
SIG_BLOCK = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # 13: link id, 6-byte timestamp, 6-byte signature
_V1 = mavlink.PROTOCOL_MARKER_V1


class SigningError(CagetrackError):
    """A key file or signing state that cannot be used."""


def now_ticks(t_s: float | None = None) -> int:
    """MAVLink signing time (10 us units since 2015) of the wall clock, or of ``t_s`` (Unix seconds)."""
    t = time.time() if t_s is None else t_s
    return max(0, int((t - EPOCH_2015_S) * TICKS_PER_S))


def generate_key() -> bytes:
    """A new 32-byte key from the operating system's cryptographic source (:mod:`secrets`)."""
    return secrets.token_bytes(KEY_LEN)


def passphrase_key(passphrase: str) -> bytes:
    """The key MAVProxy's ``signing`` module derives from a passphrase: sha256 of its ASCII bytes."""
    if not passphrase:
        raise SigningError("an empty passphrase")
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def key_id(key: bytes) -> str:
    """A short name for a key (8 hex digits of a domain-separated hash): says which key, reveals nothing of it."""
    return hashlib.sha256(b"cagetrack signing key id\0" + key).hexdigest()[:8]


def write_key_file(path: Path, key: bytes, overwrite: bool = False) -> Path:
    """Write ``key`` as 64 hex digits to a new file of mode 0600 (created so: never readable by others)."""
    if len(key) != KEY_LEN:
        raise SigningError(f"a signing key is {KEY_LEN} bytes, not {len(key)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise SigningError(f"{path} exists: a key is never overwritten (remove it first)") from None
    try:
        os.fchmod(fd, 0o600)  # an existing file kept its old mode through O_TRUNC
        os.write(fd, key.hex().encode() + b"\n")
    finally:
        os.close(fd)
    return path


def read_key_file(path: Path) -> bytes:
    """The key in a key file (64 hex digits); refused if group or others may read it, or malformed."""
    path = Path(path)
    try:
        st = path.stat()
        text = path.read_text().strip()
    except OSError as exc:
        raise SigningError(f"cannot read the signing key {path}: {exc.strerror}") from None
    if st.st_mode & 0o077:
        raise SigningError(f"{path} is readable by others (mode {st.st_mode & 0o777:o}): chmod 600 it")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise SigningError(f"{path} is not a signing key: expected {2 * KEY_LEN} hex digits") from None
    if len(key) != KEY_LEN:
        raise SigningError(f"{path} holds {len(key)} bytes: a signing key is {KEY_LEN}")
    return key


def signature(key: bytes, signed_part: bytes | bytearray) -> bytes:
    """The 6 signature bytes of a frame: ``sha256(key + frame up to and including the timestamp)[:6]``."""
    return hashlib.sha256(key + bytes(signed_part)).digest()[:6]


def frame_fields(frame: bytes | bytearray) -> tuple[int, int, int, int, int]:
    """(msgid, sysid, compid, link id, timestamp) of a signed MAVLink 2 frame."""
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    lo, hi = struct.unpack_from("<IH", frame, len(frame) - 12)
    return msgid, frame[5], frame[6], frame[-SIG_BLOCK], lo | hi << 32


class SigningState:
    """A node's signing: the key, its streams' timestamps, its own timestamp; optionally on disk.

    Parameters
    ----------
    key : bytes
        The 32-byte secret key.
    state_dir : Path, optional
        Where ``signing.key`` and ``signing-timestamps.json`` are kept (none: in memory only).
    timestamp : int
        This system's signing time to start from (10 us since 2015); the wall clock if later.

    Attributes
    ----------
    streams : dict of (sysid, compid, link_id) to int
        The newest timestamp of each stream whose frames verified.
    refused : dict of str to int
        Frames refused per kind (:data:`REFUSAL_KINDS`).
    """

    def __init__(self, key: bytes, state_dir: Path | None = None, timestamp: int = 0,
                 streams: dict[tuple[int, int, int], int] | None = None) -> None:
        if len(key) != KEY_LEN:
            raise SigningError(f"a signing key is {KEY_LEN} bytes, not {len(key)}")
        self.key = bytes(key)
        self.state_dir = Path(state_dir) if state_dir is not None else None
        self.timestamp = max(timestamp, now_ticks())
        self.streams: dict[tuple[int, int, int], int] = dict(streams or {})
        self.refused: dict[str, int] = dict.fromkeys(REFUSAL_KINDS, 0)
        self._tx: list[Any] = []  # the pymavlink MAVLinkSigning of every link signing with this key
        self._lock = threading.Lock()
        self._next_save = time.monotonic() + SAVE_PERIOD_S  # saved at start by whoever made it (load_or_provision)
        self._saving: threading.Thread | None = None
        self._save_lock = threading.Lock()  # the saver thread and the exit's save write the same file

    # --- on disk ------------------------------------------------------------------------

    @classmethod
    def load(cls, state_dir: Path) -> SigningState | None:
        """The state kept in ``state_dir`` (None if it holds no key); the timestamp restored above the stored one."""
        state_dir = Path(state_dir)
        if not (state_dir / KEY_FILE).exists():
            return None
        key = read_key_file(state_dir / KEY_FILE)
        stored, streams = 0, {}
        path = state_dir / STATE_FILE
        if path.exists():
            try:
                doc = json.loads(path.read_text())
                stored = int(doc["timestamp"])
                streams = {tuple(int(x) for x in k.split("/")): int(v) for k, v in doc.get("streams", {}).items()}
            except (OSError, ValueError, KeyError, TypeError) as exc:
                # no stored time: restart a minute ahead of the wall clock rather than trust nothing at all
                log.warning("signing state %s unreadable (%s): timestamps start from the wall clock", path, exc)
                stored = now_ticks()
        state = cls(key, state_dir, min(MAX_TIMESTAMP, stored + RESTORE_MARGIN_TICKS), streams)  # type: ignore[arg-type]
        return state

    def save(self) -> None:
        """Write the key (if not yet there) and the timestamps to the state directory (atomically)."""
        if self.state_dir is None:
            return
        with self._save_lock:
            self._save(self.state_dir)

    def _save(self, state_dir: Path) -> None:
        state_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        key_path = state_dir / KEY_FILE
        if not key_path.exists() or read_key_file(key_path) != self.key:
            write_key_file(key_path, self.key, overwrite=True)
        with self._lock:
            doc = {"timestamp": self.current(),
                   "streams": {f"{s}/{c}/{lk}": ts for (s, c, lk), ts in self.streams.items()}}
        tmp = state_dir / (STATE_FILE + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            json.dump(doc, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, state_dir / STATE_FILE)

    def tick(self, now_s: float | None = None) -> None:
        """Keep the signing time up with the wall clock; save every :data:`SAVE_PERIOD_S` (call often).

        The save (an fsync) runs in a thread of its own: a slow disk must not stall a control step.
        """
        now_s = time.monotonic() if now_s is None else now_s
        if now_s < self._next_save:
            return
        self._next_save = now_s + SAVE_PERIOD_S
        wall = now_ticks()
        with self._lock:
            self.timestamp = max(self.timestamp, wall)
            for s in self._tx:
                s.timestamp = max(s.timestamp, wall)
        if self.state_dir is not None and (self._saving is None or not self._saving.is_alive()):
            self._saving = threading.Thread(target=self._save_logged, name="signing-save", daemon=True)
            self._saving.start()

    def _save_logged(self) -> None:
        try:
            self.save()
        except (OSError, SigningError) as exc:
            log.warning("cannot save the signing state in %s: %s", self.state_dir, exc)

    def forget(self) -> None:
        """Signing switched off: remove the key from the state directory (the timestamps stay)."""
        if self.state_dir is not None:
            (self.state_dir / KEY_FILE).unlink(missing_ok=True)

    # --- outgoing -----------------------------------------------------------------------

    def current(self) -> int:
        """This system's signing time: the newest of its own and every link's (10 us since 2015)."""
        return max([self.timestamp, *(int(s.timestamp) for s in self._tx)])

    def configure_tx(self, mav: Any, link_id: int) -> None:
        """Make a pymavlink ``MAVLink`` sign what it sends with this key as ``link_id``."""
        sig = mav.signing
        with self._lock:
            sig.secret_key = self.key
            sig.link_id = link_id
            sig.timestamp = max(self.current(), sig.timestamp)
            sig.sign_outgoing = True
            sig.allow_unsigned_callback = None
            if sig not in self._tx:
                self._tx.append(sig)

    def release_tx(self, mav: Any) -> None:
        """Stop signing on that ``MAVLink`` (the key is dropped from it)."""
        sig = mav.signing
        with self._lock:
            if sig in self._tx:
                self.timestamp = max(self.timestamp, sig.timestamp)
                self._tx.remove(sig)
        sig.sign_outgoing = False
        sig.secret_key = None

    # --- incoming: the verify-first check -----------------------------------------------

    def check(self, frame: bytes | bytearray) -> tuple[str, str] | None:
        """None if ``frame`` (a whole MAVLink frame whose CRC is good) may be taken; else (kind, reason).

        The signature is verified before the timestamp is looked at, so a frame that does not
        verify never moves a stream's timestamp.
        """
        if frame[0] == _V1:
            if frame[5] in EXEMPT:
                return None
            self._count("mavlink1")
            return "mavlink1", "MAVLink 1 frame (cannot be signed)"
        msgid = frame[7] | frame[8] << 8 | frame[9] << 16
        if not frame[2] & mavlink.MAVLINK_IFLAG_SIGNED:
            if msgid in EXEMPT:
                return None
            self._count("unsigned")
            return "unsigned", f"unsigned frame (message id {msgid}) from system {frame[5]}"
        sig = signature(self.key, frame[:-6])
        if not hmac.compare_digest(sig, bytes(frame[-6:])):
            self._count("bad_signature")
            return "bad_signature", f"signature does not verify (message id {msgid}, system {frame[5]})"
        _, sysid, compid, link_id, ts = frame_fields(frame)
        stream = (sysid, compid, link_id)
        with self._lock:
            last = self.streams.get(stream)
            if last is not None and ts <= last:
                self.refused["replay"] += 1
                return "replay", f"replayed or old frame: timestamp {ts} not after {last} " \
                                 f"(system {sysid} link {link_id})"
            if last is None and ts + NEW_STREAM_WINDOW_TICKS < self.current():
                self.refused["replay"] += 1
                return "replay", f"new stream (system {sysid} link {link_id}) more than a minute in the past"
            self.streams[stream] = ts
            if len(self.streams) > MAX_STREAMS:  # only key holders create streams; keep the newest
                del self.streams[min(self.streams, key=lambda k: self.streams[k])]
            self.timestamp = max(self.timestamp, ts)  # the spec: our time follows the newest verified frame
        return None

    def _count(self, kind: str) -> None:
        with self._lock:
            self.refused[kind] += 1


def setup_signing_msg(target_system: int, target_component: int, key: bytes, timestamp: int | None = None
                      ) -> mavlink.MAVLink_setup_signing_message:
    """SETUP_SIGNING carrying ``key`` (its frame holds the key: never record or print it)."""
    if len(key) != KEY_LEN:
        raise SigningError(f"a signing key is {KEY_LEN} bytes, not {len(key)}")
    return mavlink.MAVLink_setup_signing_message(target_system, target_component, list(key),
                                                 now_ticks() if timestamp is None else timestamp)


def is_setup_signing(msg: Any) -> bool:
    """Whether ``msg`` is SETUP_SIGNING (kept out of .tlog, .rrd, logs: its bytes are the key)."""
    return bool(msg.get_msgId() == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING)


def key_from_setup(msg: Any) -> bytes | None:
    """The key a SETUP_SIGNING carries; None when it switches signing off (key and timestamp all zero)."""
    key = bytes(msg.secret_key)
    if not any(key) and msg.initial_timestamp == 0:
        return None
    if len(key) != KEY_LEN:
        raise SigningError(f"SETUP_SIGNING key of {len(key)} bytes")
    return key


def load_or_provision(state_dir: Path | None, key_file: Path | None) -> SigningState | None:
    """A node's signing at start: the key file given (kept in the state directory), else the state directory's."""
    state = SigningState.load(state_dir) if state_dir is not None else None
    if key_file is not None:
        key = read_key_file(key_file)
        if state is None or state.key != key:
            stored = state.current() if state is not None else 0
            state = SigningState(key, state_dir, stored)
        state.save()
    return state
