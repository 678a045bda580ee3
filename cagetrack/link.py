"""Transports for MAVLink 2 frames: UDP and Zenoh, selected by one connection string.

Connection strings
------------------
``udpin:HOST:PORT``
    Bind HOST:PORT; reply to whoever sent the last valid frame (mavutil's ``udpin``), except
    that a new sender takes over only once the current peer has sent nothing valid for
    :attr:`UdpLink.PEER_HOLD_S` (another sender's frames must not steal a live link). While
    the peer talks the socket is *connected* to it, so the kernel turns away every other
    sender's datagrams before they fill the socket's buffer: a flood from elsewhere costs the
    process nothing and cannot crowd the peer's datagrams out (the sensor link). Once the
    peer is silent for the hold, the socket is disconnected and any sender may take over.
    ``udp:HOST:PORT`` means the same, as in mavutil.
``udpout:HOST:PORT``
    Send to HOST:PORT from an ephemeral port and receive the replies (mavutil's ``udpout``).
``zenoh:ENDPOINT[,ENDPOINT...][?listen=1]``
    A Zenoh session. With ``?listen=1`` (the ground station's default) it is a *peer*
    listening on the endpoints; otherwise it is a *client* connecting to them, and the
    listening peer routes between its clients (sim bridge <-> vehicle included). Multicast
    scouting is off: only the explicit endpoints are used. For multi-host use, start a Zenoh router
    (``docs/zenoh-router.json5``) and give every process ``zenoh:tcp/ROUTER:7447``.
    TLS endpoints (``zenoh:tls/ROUTER:7447``) need the process's certificates, named by the
    environment variable ``CAGETRACK_ZENOH_CERTS`` (:mod:`cagetrack.certs`): the session then
    presents its role's certificate (mutual authentication), which the router's access
    control matches (``docs/zenoh-router-tls.json5``, ``docs/security.md``).

Frames travel as the bytes of one or more whole MAVLink frames per datagram or per Zenoh
sample. Zenoh key expressions are per vehicle system id (:func:`key`)::

    cagetrack/<sysid>/mavlink/sim2veh    sim bridge -> vehicle   (HIL sensors)
    cagetrack/<sysid>/mavlink/veh2sim    vehicle -> sim bridge   (HIL actuators)
    cagetrack/<sysid>/mavlink/veh2gcs    vehicle -> ground       (telemetry, acks, params)
    cagetrack/<sysid>/mavlink/gcs2veh    ground -> vehicle       (commands, setpoints)
    cagetrack/<sysid>/mavlink/cage2gcs   cage sensor -> ground   (cage depth)
    cagetrack/<sysid>/mavlink/ctl2sim    test operator -> sim bridge (MAV_CMD_INJECT_FAILURE)
    cagetrack/<sysid>/mavlink/sim2ctl    sim bridge -> test operator (COMMAND_ACK)

Received frames go into one :class:`Inbox` per process, tagged with the link's name, so a
node's loop waits on one place with a timeout. There is no reader thread: the thread that
calls :meth:`Inbox.get` reads the links itself, one selector over the process's UDP sockets
and a wake pipe for the Zenoh links (whose subscriber callback only appends the sample's
bytes and wakes the selector), so a UDP frame costs no thread handoff on its way to the
node's loop and a Zenoh sample one short one. Each :meth:`Inbox.get` first takes what is
readable now on every link (a bounded number of datagrams per link), then hands out the
frame of the most urgent link. The inbox holds one bounded queue per link (a frame that finds
its link's queue full is dropped and counted) and hands out the links in a priority order
(the agent: sensor link first), so a flood on one link can neither grow memory nor starve
another. Frames that do not parse are counted per link and kind (:data:`BAD_KINDS`) and
dropped as they are read: they never reach a node's handlers, never stop a link, and cost a
header check and at most one CRC each (a datagram's bytes before the first MAVLink start byte
are skipped in one ``bytes.find``, not byte by byte in Python).

:meth:`Link.send_all` puts several frames in one datagram (one Zenoh sample), as MAVLink
over UDP allows: the agent's telemetry of a step and the sim bridge's sensor step each cost
one system call. A link with link faults configured (:attr:`Link.impair` with faults) sends
each frame in its own datagram, so the faults act on frames as they always have.

Signing (:meth:`Link.enable_signing`, :mod:`cagetrack.signing`): a link signs every frame it
sends as its own link id, and a received frame whose CRC is good must then pass the verify-first
check; the refused (unsigned, bad signature, replay, MAVLink 1) are counted per kind like the
frames that do not parse, as they are read, and never queued. SETUP_SIGNING, whose bytes are
the key, is never written to the ``.tlog`` nor passed to ``on_send``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import selectors
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from cagetrack.errors import CagetrackError
from cagetrack.messages import new_mav
from cagetrack.signing import REFUSAL_KINDS, SigningState, is_setup_signing

log = logging.getLogger("cagetrack.link")

#: "unused": the side of a one-way link (the cage sensor) that nobody publishes or reads
DIRECTIONS = ("sim2veh", "veh2sim", "veh2gcs", "gcs2veh", "cage2gcs", "unused", "ctl2sim", "sim2ctl")
#: UDP port offsets from the base port of ``udp:HOST:PORT`` (see :func:`plan_links`).
UDP_OFFSETS = {"ground": 0, "cage": 1, "hil": 10, "control": 12}
DEFAULT_UDP = "udp:127.0.0.1:14550"
DEFAULT_ZENOH = "zenoh:tcp/127.0.0.1:7447"
#: Seconds a thread holds the GIL while another waits for it, in a process with a Zenoh session.
GIL_SWITCH_S = 0.001
#: Zenoh directions of the control loop: the sensor step, the planes, the cage reading and the setpoints (with the
#: ground's commands). Their publishers are express (each sample sent at once, never batched with others) at
#: Zenoh's highest priority; the telemetry (veh2gcs) and the fault-injection control keep Zenoh's defaults.
CONTROL_DIRECTIONS = frozenset({"sim2veh", "veh2sim", "cage2gcs", "gcs2veh"})
#: Per node: the role whose certificate its Zenoh session presents (the router's ACL subject).
NODE_ROLES = {"sim": "sim", "sim-control": "sim", "agent": "vehicle", "gcs": "gcs", "injector": "injector"}


def key(sysid: int, direction: str) -> str:
    """Zenoh key expression of a vehicle's MAVLink stream in one direction."""
    if direction not in DIRECTIONS:
        raise CagetrackError(f"unknown direction {direction!r}; known: {', '.join(DIRECTIONS)}")
    return f"cagetrack/{sysid}/mavlink/{direction}"


@dataclass(slots=True)
class Received:
    """A frame from a link: the parsed message, the link's name, wall time of arrival."""

    link: str
    msg: Any
    t_wall: float


class Inbox:
    """One bounded queue per link, served in a priority order; the links are read by the thread that waits.

    Parameters
    ----------
    priority : sequence of str
        Link names, most urgent first; :meth:`get` always takes from the first non-empty
        queue in this order (links not named come after, in the order they first delivered).
    maxlen : int
        Frames each link's queue holds; a frame arriving at a full queue is dropped and
        counted in :attr:`dropped`.

    Attributes
    ----------
    dropped : dict of str to int
        Per link: frames dropped because its queue was full.
    """

    #: Datagrams (Zenoh samples) read per link per :meth:`get` before the queues are served: a flood on one
    #: link costs the loop at most this much parsing per frame it hands out.
    READ_BUDGET = 64
    #: Seconds between the udpin links' peer-silence checks.
    HOLD_CHECK_S = 0.1

    def __init__(self, priority: Sequence[str] = (), maxlen: int = 1024) -> None:
        if maxlen < 1:
            raise CagetrackError(f"inbox maxlen {maxlen} must be >= 1")
        self.maxlen = maxlen
        self._order: list[str] = list(dict.fromkeys(priority))
        self._queues: dict[str, deque[Received]] = {name: deque() for name in self._order}
        self.dropped: dict[str, int] = dict.fromkeys(self._order, 0)
        self._cond = threading.Condition()
        self._links: list[Link] = []  # attached links (read by _pump)
        self._sel: selectors.BaseSelector | None = None  # created with the first link: a bare inbox needs no fds
        self._wake_r = self._wake_w = -1
        self._waiting = False  # a thread is (about to be) blocked in the selector: put() and Zenoh samples wake it
        self._pumping = threading.Lock()
        self._next_hold_check = 0.0

    # --- the links read here --------------------------------------------------------------

    def _selector(self) -> selectors.BaseSelector:
        if self._sel is None:
            self._sel = selectors.DefaultSelector()
            self._wake_r, self._wake_w = os.pipe()
            os.set_blocking(self._wake_r, False)
            os.set_blocking(self._wake_w, False)
            self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        return self._sel

    def attach(self, link: Link, fileobj: Any = None) -> None:
        """Read ``link`` in :meth:`get`: its socket ``fileobj`` when readable, its :meth:`Link._read_pending` always."""
        sel = self._selector()
        with self._cond:
            self._links.append(link)
        if fileobj is not None:
            sel.register(fileobj, selectors.EVENT_READ, link)

    def detach(self, link: Link, fileobj: Any = None) -> None:
        """Stop reading ``link`` (its close)."""
        with self._cond:
            if link in self._links:
                self._links.remove(link)
        if fileobj is not None and self._sel is not None:
            try:
                self._sel.unregister(fileobj)
            except (KeyError, ValueError):
                pass
        if not self._links and self._sel is not None:
            sel, r, w = self._sel, self._wake_r, self._wake_w
            self._sel, self._wake_r, self._wake_w = None, -1, -1  # (before the close: a late wake writes nowhere)
            sel.close()
            os.close(r)
            os.close(w)

    def wake(self) -> None:
        """Wake a :meth:`get` blocked in the selector (from any thread; a no-op when nobody waits)."""
        if self._waiting and self._wake_w >= 0:
            try:
                os.write(self._wake_w, b"\0")
            except (BlockingIOError, OSError):
                pass  # the pipe is full (a wake is pending anyway) or closing

    def _pump(self, wait_s: float) -> None:
        """Read every link: what is readable now, or wait up to ``wait_s`` for something to be."""
        if self._sel is None or not self._pumping.acquire(blocking=False):
            # no links here, or another thread reads them: wait for what it (or a put) queues
            if wait_s > 0:
                with self._cond:
                    if not any(self._queues.values()):
                        self._cond.wait(wait_s)
            return
        try:
            sel = self._sel
            links = self._links
            if wait_s > 0:
                self._waiting = True
                # a put() or a Zenoh sample that came before _waiting was set woke nobody: do not block on it
                if any(self._queues.values()) or any(lk._has_pending() for lk in links):
                    wait_s = 0.0
            events = sel.select(wait_s)
            self._waiting = False
            for key, _ in events:
                link = key.data
                if link is None:
                    try:
                        os.read(self._wake_r, 4096)
                    except BlockingIOError:
                        pass
                else:
                    link._read_ready(self.READ_BUDGET)
            for link in links:
                if link._has_pending():
                    link._read_pending(self.READ_BUDGET)
            now = time.monotonic()
            if now >= self._next_hold_check:
                self._next_hold_check = now + self.HOLD_CHECK_S
                for link in links:
                    link._idle(now)
        finally:
            self._waiting = False
            self._pumping.release()

    # --- the queues -----------------------------------------------------------------------

    def put(self, r: Received) -> bool:
        """Queue a frame; False (and counted) if its link's queue is full."""
        with self._cond:
            q = self._queues.get(r.link)
            if q is None:  # a link not in the priority order: served after those that are
                q = self._queues[r.link] = deque()
                self._order.append(r.link)
                self.dropped[r.link] = 0
            if len(q) >= self.maxlen:
                self.dropped[r.link] += 1
                return False
            q.append(r)
            self._cond.notify()
        self.wake()  # (a frame put by another thread: the reader of the links is blocked in the selector)
        return True

    def _pop(self) -> Received | None:
        for name in self._order:
            q = self._queues[name]
            if q:
                return q.popleft()
        return None

    def get(self, timeout_s: float) -> Received | None:
        """The next frame of the most urgent link that has one, or None after ``timeout_s``.

        The links are read first (what is readable now), so a frame that has just arrived on an urgent link
        is handed out before a backlog of a less urgent one.
        """
        end = None
        wait = 0.0
        while True:
            self._pump(wait)
            with self._cond:
                r = self._pop()
            if r is not None or timeout_s <= 0:
                return r
            now = time.monotonic()
            if end is None:
                end = now + timeout_s
            wait = end - now
            if wait <= 0:
                return None

    def __len__(self) -> int:
        with self._cond:
            return sum(len(q) for q in self._queues.values())

    def queued(self, link: str) -> int:
        """Frames waiting on ``link``."""
        with self._cond:
            q = self._queues.get(link)
            return len(q) if q is not None else 0


#: Kinds of frames that do not parse, as counted per link (:attr:`Link.bad_by_kind`).
#: With signing on (:mod:`cagetrack.signing`), frames refused by the signature check count here too.
BAD_KINDS = ("bad_prefix", "bad_crc", "truncated", "unknown_id", "malformed", *REFUSAL_KINDS)
#: A short label per kind, for log lines and texts.
BAD_KIND_LABELS = {"bad_prefix": "bad prefix (no MAVLink start byte)", "bad_crc": "bad CRC",
                   "truncated": "truncated frame", "unknown_id": "unknown message id",
                   "malformed": "malformed frame", "unsigned": "unsigned (signing on)",
                   "bad_signature": "bad signature", "replay": "replayed or old signed frame",
                   "mavlink1": "MAVLink 1 (signing on)"}
_V1, _V2 = mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2
_V1_BYTE, _V2_BYTE = bytes([_V1]), bytes([_V2])


#: Bytes of frames :meth:`Link.send_all` puts in one datagram at most (below a loopback or Ethernet MTU's payload).
DATAGRAM_BYTES = 1200


class _Discard:
    """A pymavlink ``file`` that drops what it is given (:meth:`Link.send_all` takes the frame bytes itself)."""

    def write(self, buf: bytes) -> None:
        pass


_COLLECT = _Discard()


def _next_magic(data: bytes, start: int) -> int:
    """Index of the next MAVLink start byte at or after ``start`` (len(data) if none); C speed."""
    a, b = data.find(_V2_BYTE, start), data.find(_V1_BYTE, start)
    if a < 0:
        return b if b >= 0 else len(data)
    return a if b < 0 or a < b else b


class Link:
    """A bidirectional MAVLink stream; subclasses move the bytes.

    Attributes
    ----------
    rx_frames, bad_frames, tx_frames : int
        Counters: parsed frames, frames that failed to parse (bad CRC, bad prefix,
        truncated, unknown id, malformed), frames sent.
    bad_by_kind : dict of str to int
        ``bad_frames`` per kind (:data:`BAD_KINDS`); ``bad_bytes`` their bytes.
    last_bad : dict of str to str
        The latest reason per kind (for the node's rate-limited report).
    signing : SigningState or None
        With signing on (:meth:`enable_signing`): every frame sent is signed as this link's
        link id, and every frame received must pass :meth:`SigningState.check` (verify first)
        before it is queued; refusals count per kind like frames that do not parse.
    """

    def __init__(self, name: str, inbox: Inbox, sysid: int, compid: int) -> None:
        self.name = name
        self.inbox = inbox
        self.tx = new_mav(sysid, compid)
        self.tx.file = self  # pymavlink's send() writes here
        self._parser = new_mav(sysid, compid)
        self.rx_frames = 0
        self.bad_frames = 0
        self.bad_bytes = 0
        self.bad_by_kind: dict[str, int] = dict.fromkeys(BAD_KINDS, 0)
        self.last_bad: dict[str, str] = {}
        self.tx_frames = 0
        self.tlog: Any = None  # optional gcs.recordings.tlog.TlogWriter (write_frame): every frame in and out
        self.on_send: Any = None  # optional callable(msg): every frame sent (the ground station's dashboard)
        self.impair: Any = None  # optional cagetrack.impair.Impairment: link faults on every datagram, both ways
        self.signing: SigningState | None = None
        #: optional callable(msg) -> bool: udpin takes a datagram's sender as its peer only if one of its frames
        #: passes (the node's "who may send" rule: a stranger's valid frames must not redirect the replies)
        self.peer_filter: Any = None
        self._lock = threading.Lock()
        self._rx_lock = threading.Lock()

    def enable_signing(self, state: SigningState, link_id: int) -> None:
        """Sign every frame sent as ``link_id`` and refuse received frames that do not verify."""
        with self._lock:
            state.configure_tx(self.tx, link_id)
            self.signing = state

    def disable_signing(self) -> None:
        """Back to unsigned frames, every frame taken."""
        with self._lock:
            if self.signing is not None:
                self.signing.release_tx(self.tx)
            self.signing = None

    # pymavlink file protocol
    def write(self, buf: bytes) -> None:
        if self.impair is not None:
            self.impair.outgoing(bytes(buf), self._transmit)
        else:
            self._transmit(bytes(buf))

    def _encode(self, msg: Any) -> bool:
        """Encode ``msg`` into ``tx.file`` (under ``_lock``), count and record it; whether it is SETUP_SIGNING."""
        self.tx.send(msg)
        self.tx_frames += 1
        secret = is_setup_signing(msg)  # its bytes carry the key: never recorded
        if self.tlog is not None and not secret:
            self.tlog.write_frame(msg.get_msgbuf())
        return secret

    def send(self, msg: Any) -> None:
        """Encode ``msg`` with this node's identity and send it."""
        with self._lock:
            secret = self._encode(msg)
        if self.on_send is not None and not secret:
            self.on_send(msg)

    def send_all(self, msgs: list[Any]) -> None:
        """Send several messages, each its own frame, together in as few datagrams as fit (:data:`DATAGRAM_BYTES`).

        With link faults configured (:attr:`impair` with faults) each frame goes in its own datagram, so
        that loss, duplication and reordering act on frames as they always have.
        """
        if len(msgs) < 2 or (self.impair is not None and self.impair.faults):
            for m in msgs:
                self.send(m)
            return
        bufs: list[bytes] = []
        secrets: list[bool] = []
        with self._lock:
            self.tx.file = _COLLECT
            try:
                for m in msgs:
                    secrets.append(self._encode(m))
                    bufs.append(bytes(m.get_msgbuf()))
            finally:
                self.tx.file = self
        if self.on_send is not None:
            for m, secret in zip(msgs, secrets, strict=True):
                if not secret:
                    self.on_send(m)
        out: list[bytes] = []
        size = 0
        for b in bufs:
            if out and size + len(b) > DATAGRAM_BYTES:
                self.write(b"".join(out))
                out, size = [], 0
            out.append(b)
            size += len(b)
        if out:
            self.write(b"".join(out))

    def _transmit(self, data: bytes) -> None:
        raise NotImplementedError

    def _deliver(self, data: bytes) -> int:
        """Parse one datagram/sample (left-overs are a truncated frame); the good frames' count."""
        if self.impair is not None:
            return int(self.impair.incoming(data, self._deliver_unimpaired))
        return self._deliver_unimpaired(data)

    def _deliver_unimpaired(self, data: bytes) -> int:
        with self._rx_lock:
            return self._deliver_locked(data)

    def _on_valid(self, msgs: list[Any]) -> None:
        """Called before the frames of a datagram with at least one valid frame are queued."""

    # the inbox's reading (Inbox._pump, in the thread that waits for frames)
    def _read_ready(self, budget: int) -> None:
        """The link's socket is readable: read up to ``budget`` datagrams."""

    def _has_pending(self) -> bool:
        """Whether samples received outside the selector (Zenoh) wait to be parsed."""
        return False

    def _read_pending(self, budget: int) -> None:
        """Parse up to ``budget`` of those samples."""

    def _idle(self, now: float) -> None:
        """A periodic look at the link's own timers (udpin: the peer's silence)."""

    def _bad(self, kind: str, nbytes: int, reason: str) -> None:
        self.bad_frames += 1
        self.bad_bytes += nbytes
        self.bad_by_kind[kind] += 1
        self.last_bad[kind] = reason

    def _frames(self, data: bytes) -> list[Any]:
        """The valid frames of a datagram; the rest counted by kind.

        A frame never spans two datagrams. The framing is pymavlink's (start byte, length,
        incompat flags, signature block), done here so that garbage costs C-speed scans
        instead of pymavlink's byte-by-byte robust-mode loop; each complete frame is then
        decoded (CRC, fields) by pymavlink's own ``decode``.
        """
        out: list[Any] = []
        n, i = len(data), 0
        decode = self._parser.decode
        while i < n:
            j = _next_magic(data, i)
            if j > i:
                self._bad("bad_prefix", j - i, f"bad prefix ({j - i} bytes before a MAVLink start byte)")
                i = j
                if i >= n:
                    break
            v2 = data[i] == _V2
            hdr = mavlink.HEADER_LEN_V2 if v2 else mavlink.HEADER_LEN_V1
            if n - i < 3:
                self._bad("truncated", n - i, f"truncated frame ({n - i} bytes)")
                break
            length = hdr + 2 + data[i + 1]
            flags = data[i + 2] if v2 else 0
            if flags & mavlink.MAVLINK_IFLAG_SIGNED:
                length += mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
            if n - i < length:
                self._bad("truncated", n - i, f"truncated frame ({n - i} of {length} bytes)")
                break
            frame = bytearray(data[i:i + length])
            i += length
            if flags & ~mavlink.MAVLINK_IFLAG_SIGNED:
                self._bad("malformed", length, f"invalid incompat_flags 0x{flags:x}")
                continue
            try:
                m = decode(frame)
            except mavlink.MAVError as exc:
                why = str(exc.message)
                self._bad("bad_crc" if "CRC" in why else "malformed", length, why)
                continue
            except Exception as exc:  # pymavlink raises others on some corrupt input
                self._bad("malformed", length, f"parse error: {exc}")
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                self._bad("unknown_id", length, f"unknown message id {m.get_type()[8:]}")
                continue
            signing = self.signing
            if signing is not None and (refusal := signing.check(frame)) is not None:
                self._bad(refusal[0], length, refusal[1])
                continue
            out.append(m)
        return out

    def _deliver_locked(self, data: bytes) -> int:
        msgs = self._frames(data)
        if not msgs:
            return 0
        self._on_valid(msgs)
        now = time.time()
        for m in msgs:
            self.rx_frames += 1
            if self.tlog is not None and not is_setup_signing(m):
                self.tlog.write_frame(m.get_msgbuf())
            self.inbox.put(Received(self.name, m, now))
        return len(msgs)

    def close(self) -> None:
        """Stop receiving and release the transport."""


class UdpLink(Link):
    """``udpin`` (bind, reply to last sender) or ``udpout`` (send to a fixed address)."""

    #: udpin: seconds the current peer must be silent before another sender becomes the peer.
    PEER_HOLD_S = 2.0

    def __init__(self, name: str, inbox: Inbox, sysid: int, compid: int, mode: str, host: str,
                 port: int, peer_filter: Any = None) -> None:
        super().__init__(name, inbox, sysid, compid)
        self.peer_filter = peer_filter  # before the first read: the first datagram may be a stranger's
        self.mode = mode
        self._peer_heard = -float("inf")
        self._connected = False  # udpin: the socket is connected to its live peer (see the module docstring)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        if mode == "udpin":
            try:
                self.sock.bind((host, port))
            except OSError as exc:
                self.sock.close()
                raise CagetrackError(f"{name}: cannot bind udp {host}:{port}: {exc}") from exc
            self.peer: tuple[str, int] | None = None
        else:
            self.sock.bind((host if host.startswith("127.") else "", 0))
            self.peer = (host, port)
        self.sock.setblocking(False)  # read by the inbox's selector (Inbox._pump), in the thread that waits
        self._addr: Any = None
        self._closed = False
        inbox.attach(self, self.sock)

    def _read_ready(self, budget: int) -> None:
        recv, deliver = self.sock.recvfrom, self._deliver
        for _ in range(budget):
            try:
                data, addr = recv(65535)
            except BlockingIOError:
                return
            except OSError:
                if self._closed:
                    return
                continue  # e.g. ICMP port unreachable on Linux after a send: the peer is not up yet
            self._addr = addr
            deliver(data)

    def _idle(self, now: float) -> None:
        if self._connected and now - self._peer_heard > self.PEER_HOLD_S:
            self._disconnect()

    def _on_valid(self, msgs: list[Any]) -> None:
        # Answer whoever sent the last *valid* frame: garbage must not steal the link, nor may a
        # second sender while the peer is alive (a restarted peer, on a new port, is taken after the hold),
        # nor a sender whose frames the node would refuse (peer_filter: not the system it expects).
        if self.mode == "udpin":
            if self.peer_filter is not None and not any(self.peer_filter(m) for m in msgs):
                return
            now = time.monotonic()
            if self._addr != self.peer and now - self._peer_heard > self.PEER_HOLD_S:
                self.peer = self._addr
                try:
                    self.sock.connect(self._addr)
                    self._connected = True
                except OSError as exc:  # stays unconnected: still answers the peer, only without the filter
                    log.debug("%s: connect to %s failed: %s", self.name, self._addr, exc)
            if self._addr == self.peer:
                self._peer_heard = now

    def _disconnect(self) -> None:
        """Dissolve the socket's association (connect to AF_UNSPEC, as POSIX says) so any sender is heard."""
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        unspec = (ctypes.c_ubyte * 16)()  # a sockaddr of family AF_UNSPEC (0)
        if libc.connect(self.sock.fileno(), unspec, ctypes.sizeof(unspec)) != 0:
            log.debug("%s: disconnect failed: errno %d", self.name, ctypes.get_errno())
        self._connected = False
        log.info("%s: peer %s silent for %.1f s: listening for any sender", self.name, self.peer, self.PEER_HOLD_S)

    def _transmit(self, data: bytes) -> None:
        if self.peer is None:
            return  # udpin before anyone spoke to us: nobody to answer
        try:
            self.sock.sendto(data, self.peer)
        except OSError as exc:
            log.debug("%s: send failed: %s", self.name, exc)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.inbox.detach(self, self.sock)
        self.sock.close()


def zenoh_tls(conf: Any, role: str, endpoints: Sequence[str]) -> bool:
    """Put ``role``'s TLS settings (from ``CAGETRACK_ZENOH_CERTS``) into a zenoh config.

    Returns whether TLS was configured.

    Raises
    ------
    CagetrackError
        A ``tls/`` or ``quic/`` endpoint without certificates, or certificates not found.
    """
    from cagetrack.certs import CERTS_ENV, certs_from_env

    settings = certs_from_env(role) if role else None
    if settings is None:
        secure = [e for e in endpoints if e.startswith(("tls/", "quic/"))]
        if secure:
            raise CagetrackError(f"{secure[0]} needs certificates: set {CERTS_ENV} to this process's folder "
                                 f"(made by: cagetrack certs DIR)")
        return False
    for k, v in settings.items():
        conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return True


class ZenohSession:
    """One Zenoh peer session per process, shared by its links."""

    _cache: dict[tuple[tuple[str, ...], bool, str], ZenohSession] = {}

    def __init__(self, endpoints: tuple[str, ...], listen: bool, role: str = "") -> None:
        import zenoh

        conf = zenoh.Config()
        if listen:
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("listen/endpoints", json.dumps(list(endpoints)))
        else:
            # A client routes through the listening peer (or a router); peers connecting to
            # a peer would not reach each other without listening themselves.
            conf.insert_json5("mode", '"client"')
            conf.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
        conf.insert_json5("scouting/multicast/enabled", "false")
        zenoh_tls(conf, role, endpoints)
        # zenoh's callback thread and the node's loop share the GIL: a busy loop hands it over after this
        # (Python's default, 5 ms, was the size of the p99 setpoint-to-planes latency)
        sys.setswitchinterval(GIL_SWITCH_S)
        try:
            self.session = zenoh.open(conf)
        except Exception as exc:
            raise CagetrackError(f"cannot open zenoh session on {', '.join(endpoints)}: {exc}") from exc
        self.users = 0

    @classmethod
    def get(cls, endpoints: tuple[str, ...], listen: bool, role: str = "") -> ZenohSession:
        """The process's session for these endpoints and certificate role (opened on first use)."""
        k = (endpoints, listen, role)
        if k not in cls._cache:
            cls._cache[k] = ZenohSession(endpoints, listen, role)
        s = cls._cache[k]
        s.users += 1
        return s

    def release(self) -> None:
        """Close when the last link lets go."""
        self.users -= 1
        if self.users <= 0:
            for k, v in list(self._cache.items()):
                if v is self:
                    del self._cache[k]
            try:
                self.session.close()
            except Exception as exc:  # closing twice or at exit
                log.debug("zenoh close: %s", exc)


def publisher_qos(pub_key: str) -> dict[str, Any]:
    """The ``declare_publisher`` options of a stream (:data:`CONTROL_DIRECTIONS`).

    A control sample finding the transport's queue full is dropped (``CongestionControl.DROP``, Zenoh's default
    made explicit): the loop must not block on it, a newer step follows, and lockstep resends.
    """
    import zenoh

    if pub_key.rpartition("/")[2] not in CONTROL_DIRECTIONS:
        return {}
    return {"express": True, "priority": zenoh.Priority.REAL_TIME, "congestion_control": zenoh.CongestionControl.DROP}


class ZenohLink(Link):
    """Publishes frames on ``pub_key``, receives from ``sub_key``."""

    def __init__(self, name: str, inbox: Inbox, sysid: int, compid: int, endpoints: tuple[str, ...],
                 listen: bool, pub_key: str, sub_key: str, role: str = "") -> None:
        super().__init__(name, inbox, sysid, compid)
        self.zs = ZenohSession.get(endpoints, listen, role)
        self.pub = self.zs.session.declare_publisher(pub_key, **publisher_qos(pub_key))
        # a one-way link's other side ("unused") is not declared: a router's ACL would refuse it
        # Samples wait here, as bytes, for the inbox's reader (Inbox._pump); bounded like the inbox's queues
        self._pending: deque[bytes] = deque()
        self._pending_dropped = 0  # samples the callback found no room for (counted into the inbox's drops)
        self._closed = False
        inbox.attach(self)
        # The callback holds the GIL only to append the sample and wake the reader. A client runs it directly in
        # zenoh's network thread (one thread handoff fewer per sample: the sensor step and the planes); a
        # listening peer in zenoh's own Python thread (in its network thread it would hold up, while it waits for
        # the GIL, the routing the peer does for its clients: sim bridge <-> vehicle).
        import zenoh

        self.sub = (None if sub_key.endswith("/unused") else
                    self.zs.session.declare_subscriber(sub_key,
                                                       zenoh.handlers.Callback(self._on_sample, indirect=listen)))
        self.pub_key, self.sub_key = pub_key, sub_key

    def _on_sample(self, sample: Any) -> None:
        pending = self._pending
        if len(pending) >= self.inbox.maxlen:
            self._pending_dropped += 1
            return
        pending.append(sample.payload.to_bytes())
        if len(pending) == 1:
            self.inbox.wake()

    def _has_pending(self) -> bool:
        return bool(self._pending) or self._pending_dropped > 0

    def _read_pending(self, budget: int) -> None:
        if self._pending_dropped:
            n, self._pending_dropped = self._pending_dropped, 0
            with self.inbox._cond:
                self.inbox.dropped[self.name] = self.inbox.dropped.get(self.name, 0) + n
        pending, deliver = self._pending, self._deliver
        for _ in range(budget):
            try:
                data = pending.popleft()
            except IndexError:
                return
            deliver(data)

    def _transmit(self, data: bytes) -> None:
        try:
            self.pub.put(data)
        except Exception as exc:  # session closing
            log.debug("%s: put failed: %s", self.name, exc)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self.sub is not None:
                self.sub.undeclare()
            self.pub.undeclare()
        except Exception as exc:
            log.debug("%s: undeclare: %s", self.name, exc)
        self.inbox.detach(self)  # (after the undeclare: no callback is left to wake the inbox)
        self.zs.release()


@dataclass(frozen=True)
class LinkSpec:
    """A parsed connection string for one link of a node."""

    kind: str  # udpin | udpout | zenoh
    host: str = ""
    port: int = 0
    endpoints: tuple[str, ...] = ()
    listen: bool = False
    pub_key: str = ""
    sub_key: str = ""
    role: str = ""  # zenoh: whose certificate the session presents (NODE_ROLES)


def parse(conn: str, pub_key: str = "", sub_key: str = "", listen_default: bool = False) -> LinkSpec:
    """A connection string (see the module docstring) as a :class:`LinkSpec`."""
    scheme, _, rest = conn.partition(":")
    if scheme in ("udp", "udpin", "udpout"):
        host, _, port = rest.rpartition(":")
        try:
            p = int(port)
        except ValueError:
            raise CagetrackError(f"bad port in {conn!r}: expected udpin:HOST:PORT or udpout:HOST:PORT"
                                 ) from None
        if not host or not 0 < p < 65536:
            raise CagetrackError(f"bad connection string {conn!r}: expected udpin:HOST:PORT")
        return LinkSpec("udpout" if scheme == "udpout" else "udpin", host, p)
    if scheme == "zenoh":
        eps, _, query = rest.partition("?")
        endpoints = tuple(e for e in eps.split(",") if e)
        if not endpoints:
            raise CagetrackError(f"bad connection string {conn!r}: expected zenoh:tcp/HOST:PORT")
        listen = listen_default
        for item in filter(None, query.split("&")):
            k, _, v = item.partition("=")
            if k != "listen":
                raise CagetrackError(f"unknown zenoh option {k!r} in {conn!r} (known: listen)")
            listen = v not in ("0", "false", "no")
        return LinkSpec("zenoh", endpoints=endpoints, listen=listen, pub_key=pub_key, sub_key=sub_key)
    raise CagetrackError(f"unknown transport in {conn!r}: use udpin:, udpout:, udp: or zenoh:")


def open_link(name: str, spec: LinkSpec, inbox: Inbox, sysid: int, compid: int, peer_filter: Any = None) -> Link:
    """Open the link a spec describes (``peer_filter``: :attr:`Link.peer_filter`, set before any frame is read)."""
    if spec.kind == "zenoh":
        link: Link = ZenohLink(name, inbox, sysid, compid, spec.endpoints, spec.listen, spec.pub_key, spec.sub_key,
                               spec.role)
        link.peer_filter = peer_filter
        return link
    return UdpLink(name, inbox, sysid, compid, spec.kind, spec.host, spec.port, peer_filter)


#: Per node: link name -> (UDP mode, pub direction, sub direction); the UDP side that binds is
#: the one that is answered (udpin), the side that speaks first sends (udpout).
NODE_LINKS = {
    "sim": {"hil": ("udpout", "sim2veh", "veh2sim"), "cage": ("udpout", "cage2gcs", "unused")},
    "agent": {"hil": ("udpin", "veh2sim", "sim2veh"), "ground": ("udpout", "veh2gcs", "gcs2veh")},
    "gcs": {"ground": ("udpin", "gcs2veh", "veh2gcs"), "cage": ("udpin", "unused", "cage2gcs")},
    # the sim bridge's fault-injection control link (opened apart from its other links: optional)
    "sim-control": {"control": ("udpin", "sim2ctl", "ctl2sim")},
    "injector": {"control": ("udpout", "ctl2sim", "sim2ctl")},
}


def plan_links(node: str, transport: str, sysid: int = 1, overrides: dict[str, str] | None = None
               ) -> dict[str, LinkSpec]:
    """The links of a node for one transport string.

    ``udp:HOST:PORT`` (base port P, 14550 by default): the ground link on P (the ground
    station binds, the vehicle sends to it, as MAVLink ground stations do on 14550), the
    cage sensor on P+1 (ground station binds, sim bridge sends), the HIL link on P+10
    (vehicle binds, sim bridge sends), the sim bridge's fault-injection control link on P+12
    (sim bridge binds, ``cagetrack inject-failure`` sends). ``zenoh:...``: every link on the same session, with
    the key expressions of :func:`key`; the ground station listens on the endpoints by
    default, the others connect. ``overrides`` replace single links by their own
    connection string (e.g. ``{"ground": "udpout:127.0.0.1:14560"}``).
    """
    if node not in NODE_LINKS:
        raise CagetrackError(f"unknown node {node!r}")
    out: dict[str, LinkSpec] = {}
    scheme = transport.partition(":")[0]
    for name, (udp_mode, pub_dir, sub_dir) in NODE_LINKS[node].items():
        conn = (overrides or {}).get(name)
        if conn is None and scheme in ("udp", "udpin", "udpout"):
            base = parse(transport)
            conn = f"{udp_mode}:{base.host}:{base.port + UDP_OFFSETS[name]}"
        elif conn is None:
            conn = transport
        spec = parse(conn, key(sysid, pub_dir), key(sysid, sub_dir), listen_default=(node == "gcs"))
        out[name] = dataclasses.replace(spec, role=NODE_ROLES[node]) if spec.kind == "zenoh" else spec
    return out


def open_links(node: str, transport: str, inbox: Inbox, identity: dict[str, tuple[int, int]],
               vehicle_sysid: int = 1, overrides: dict[str, str] | None = None,
               peer_filters: dict[str, Any] | None = None) -> dict[str, Link]:
    """Open every link of a node (closing those already open if one fails).

    ``identity`` maps each link name to the (system id, component id) its frames carry;
    ``vehicle_sysid`` picks the Zenoh key expressions; ``peer_filters`` (per link name) the senders a
    udpin link may take as its peer (:attr:`Link.peer_filter`).
    """
    links: dict[str, Link] = {}
    try:
        for name, spec in plan_links(node, transport, vehicle_sysid, overrides).items():
            sysid, compid = identity[name]
            links[name] = open_link(name, spec, inbox, sysid, compid, (peer_filters or {}).get(name))
    except Exception:
        for link in links.values():
            link.close()
        raise
    return links


def run_router(listen: tuple[str, ...] = (), config_path: str | None = None, stop: Any = None,
               security_log: bool = True) -> None:
    """A Zenoh router in this process (for several hosts; zenohd does the same job).

    ``config_path``: a JSON5 Zenoh config (e.g. ``docs/zenoh-router.json5``, or
    ``docs/zenoh-router-tls.json5`` for TLS and access control); ``listen`` replaces its
    listen endpoints. With ``CAGETRACK_ZENOH_CERTS`` set, the router's TLS files are those of
    the role ``router`` there (replacing the config's paths). With TLS or access control on,
    refused TLS connections and the messages the ACL denies are logged (rate-limited:
    :func:`cagetrack.zenoh_router.log_security_events`) unless ``security_log`` is False
    (zenoh traces every ACL decision; reading them costs the router). Runs until ``stop`` (a
    :class:`cagetrack.node.StopFlag`).
    """
    import zenoh

    try:
        conf = zenoh.Config.from_file(config_path) if config_path else zenoh.Config()
    except Exception as exc:
        raise CagetrackError(f"bad zenoh config {config_path}: {exc}") from exc
    conf.insert_json5("mode", '"router"')
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    endpoints = [str(e) for e in json.loads(conf.get_json("listen/endpoints") or "[]")
                 if isinstance(e, str)] if not listen else list(listen)
    tls = zenoh_tls(conf, "router", endpoints) or any(e.startswith("tls/") for e in endpoints)
    acl = bool(json.loads(conf.get_json("access_control/enabled") or "false"))
    if (tls or acl) and security_log:
        from cagetrack.zenoh_router import log_security_events

        log_security_events()
    try:
        session = zenoh.open(conf)
    except Exception as exc:
        raise CagetrackError(f"zenoh router cannot listen on {', '.join(listen) or config_path}: {exc}") from exc
    # On stdout too: scripts and health checks read the router's id from this line.
    print(f"zenoh router {session.info.zid()} listening on {', '.join(endpoints) or 'the config endpoints'}"
          f"{' (TLS, mutual authentication)' if tls else ''}{' (access control on)' if acl else ''}",
          flush=True)
    try:
        while stop is None or not stop:
            time.sleep(0.1)
    finally:
        session.close()
