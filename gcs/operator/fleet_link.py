"""The ground station's link to a fleet: one socket, each vehicle answered at its own address.

A ground station binds the port vehicles send to (``udpin:127.0.0.1:14550``) and hears
every vehicle there; to command one it must answer at *that* vehicle's address, not at
whoever spoke last. :class:`FleetLink` keeps the address of each system id it has heard
and sends a vehicle's frames there. Frames are pymavlink MAVLink 2 (``common``), sent as
the ground station (system 255, component 190); frames that do not parse are counted in
``bad_frames`` and never stop the link.

Signing (:meth:`FleetLink.enable_signing`; the operator commands take the key file named by
``CAGETRACK_SIGNING_KEY``): frames sent are signed as link id ``LINK_IDS["operator"]``, frames
received must verify (:meth:`cagetrack.signing.SigningState.check`), the others are counted in
``refused`` per kind and dropped. SETUP_SIGNING is never passed to ``on_frame`` (no recording).
"""

from __future__ import annotations

import os
import select
import socket
import time
from collections import deque
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from cagetrack import signing as sg
from cagetrack.errors import CagetrackError
from cagetrack.messages import CAGE_SYSID, GCS_COMPID, GCS_SYSID

#: The environment variable naming the key file every operator command signs with.
KEY_ENV = "CAGETRACK_SIGNING_KEY"
#: Receive buffer asked for (the kernel grants up to net.core.rmem_max, doubled for its bookkeeping).
RCVBUF_BYTES = 1 << 23


def parse_udpin(conn: str) -> tuple[str, int]:
    """(host, port) of ``udpin:HOST:PORT`` (``udp:`` means the same); CagetrackError otherwise."""
    scheme, _, rest = conn.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in ("udpin", "udp") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise CagetrackError(f"bad connection string {conn!r}: expected udpin:HOST:PORT, e.g. udpin:127.0.0.1:14550")
    return host, int(port)


class FleetLink:
    """Bound UDP socket; per-vehicle reply addresses; every frame in and out passed to ``on_frame``.

    Parameters
    ----------
    conn : str
        ``udpin:HOST:PORT``.
    on_frame : callable(msg, outgoing: bool), optional
        Called for every parsed frame received and every frame sent (recording).
    """

    def __init__(self, conn: str, on_frame: Any = None) -> None:
        self._init_common(on_frame)
        host, port = parse_udpin(conn)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # a burst of a whole fleet's step (255 vehicles: ~2,000 datagrams) must fit while the loop is busy
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise CagetrackError(f"cannot listen on {conn}: {exc}") from exc
        self.sock.setblocking(False)  # waits go through the poller: one poll, then drain without blocking
        self._poller = select.poll()
        self._poller.register(self.sock, select.POLLIN)

    def _init_common(self, on_frame: Any) -> None:
        self.addr: dict[int, Any] = {}  # vehicle sysid -> where to answer it
        self.tx = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.on_frame = on_frame
        self.on_cage: Any = None  # (msg, vehicle): a cage-sensor frame whose vehicle the transport names
        self.pending: deque = deque()
        self.bad_frames = 0
        self.rx_frames = 0
        self.signing: sg.SigningState | None = None
        self.refused: dict[str, int] = dict.fromkeys(sg.REFUSAL_KINDS, 0)

    def enable_signing(self, state: sg.SigningState) -> None:
        """Sign what is sent (link id ``LINK_IDS["operator"]``); take only frames that verify."""
        state.configure_tx(self.tx, sg.LINK_IDS["operator"])
        self.signing = state

    def _next_datagram(self, timeout_s: float) -> tuple[bytes, Any] | None:
        """One datagram and its sender's address, or None after ``timeout_s``."""
        got = self._poll_datagram()
        if got is not None:
            return got
        if not self._poller.poll(max(1, int(timeout_s * 1000))):
            return None
        return self._poll_datagram()

    def _send_bytes(self, sysid: int, buf: bytes) -> None:
        addr = self.addr.get(sysid)
        if addr is None:
            heard = ", ".join(str(s) for s in sorted(self.addr)) or "none"
            raise CagetrackError(f"vehicle {sysid} has not been heard on this link (heard: {heard})")
        self.sock.sendto(buf, addr)

    def recv(self, timeout_s: float = 0.1) -> Any | None:
        """The next parsed frame, or None after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not self.pending:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            got = self._next_datagram(left)
            if got is None:
                return None
            self._take(got[0], got[1], True)
        return self.pending.popleft()

    def pump(self, timeout_s: float, limit: int = 1024) -> int:
        """Wait up to ``timeout_s`` for a datagram, then take every one waiting (at most ``limit``).

        The recorder's loop: each frame goes to ``on_frame`` and nowhere else (nothing is
        queued for :meth:`recv`), so one thread drains the socket in bursts and memory stays
        flat. Returns the number of datagrams taken.
        """
        got = self._next_datagram(timeout_s)
        n = 0
        while got is not None:
            self._take(got[0], got[1], False)
            n += 1
            if n >= limit:
                break
            got = self._poll_datagram()
        return n

    def _poll_datagram(self) -> tuple[bytes, Any] | None:
        """A datagram already waiting, or None (never blocks)."""
        try:
            return self.sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            return b"", None  # ICMP port unreachable from an earlier send: the vehicle is not up (yet)

    def _decode(self, data: bytes) -> list[Any]:
        """The frames of one datagram; a lone MAVLink 2 frame (what vehicles send) is decoded directly."""
        n = len(data)
        if n > 11 and data[0] == 0xFD and n == data[1] + (25 if data[2] & 1 else 12):
            # one whole frame: pymavlink's decode (CRC, unpack) without its byte-wise parser state
            return [self.parser.decode(bytearray(data))]
        msgs = self.parser.parse_buffer(data) or []
        self._reset_parser()
        return msgs

    def _reset_parser(self) -> None:
        """A frame never spans datagrams: the parser starts afresh, so garbage cannot poison the next one."""
        self.parser.buf = bytearray()
        self.parser.buf_index = 0
        self.parser.expected_length = mavlink.HEADER_LEN_V1 + 2

    def _take(self, data: bytes, addr: Any, keep: bool) -> None:
        """Decode one datagram: count it, learn the sender's address, hand each frame on (and queue it if ``keep``)."""
        if not data:
            return
        try:
            msgs = self._decode(data)
        except Exception:  # bad CRC, unknown id; pymavlink raises on some corrupt input even in robust mode
            self.bad_frames += 1
            self.parser.buf = bytearray()
            self.parser.buf_index = 0
            self.parser.expected_length = mavlink.HEADER_LEN_V1 + 2
            return
        for m in msgs:
            if m.get_type() in ("BAD_DATA", "UNKNOWN"):
                self.bad_frames += 1
                continue
            if self.signing is not None and (refusal := self.signing.check(m.get_msgbuf())) is not None:
                self.refused[refusal[0]] += 1
                continue
            self.rx_frames += 1
            if type(addr) is tuple and addr[0] == "cage":  # noqa: E721 (a UDP address is a tuple of str too)
                if self.on_cage is not None:
                    self.on_cage(m, addr[1])
                continue
            src = m.get_srcSystem()
            if src != GCS_SYSID:
                self.addr[src] = addr
            if self.on_frame is not None:
                self.on_frame(m, False)
            if keep:
                self.pending.append(m)

    def send(self, msg: Any, sysid: int, heard_only: bool = True) -> None:
        """Send ``msg`` to vehicle ``sysid`` (CagetrackError if it has never been heard, unless not ``heard_only``:
        over Zenoh a vehicle's key is known before it speaks)."""
        if heard_only and sysid not in self.addr:
            heard = ", ".join(str(s) for s in sorted(self.addr)) or "none"
            raise CagetrackError(f"vehicle {sysid} has not been heard on this link (heard: {heard})")
        buf = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) % 256
        self._send_bytes(sysid, bytes(buf))
        if self.on_frame is not None and not sg.is_setup_signing(msg):  # its bytes are the key
            self.on_frame(msg, True)

    def wait_heartbeat(self, sysid: int | None, timeout_s: float) -> Any:
        """Wait for a vehicle heartbeat (from ``sysid``, or any vehicle); CagetrackError on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.recv(deadline - time.monotonic())
            if m is not None and m.get_type() == "HEARTBEAT" and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID \
                    and (sysid is None or m.get_srcSystem() == sysid):
                return m
        heard = ", ".join(str(s) for s in sorted(self.addr)) or "none"
        who = f"vehicle {sysid}" if sysid is not None else "any vehicle"
        raise CagetrackError(f"no heartbeat from {who} within {timeout_s:g} s (heard: {heard})")

    def close(self) -> None:
        """Release the socket."""
        self.sock.close()


def parse_vehicles(spec: str) -> frozenset[int]:
    """The system ids of ``1-126``, ``1,3,5`` or ``1-10,20`` (a share of a fleet); CagetrackError otherwise."""
    out: set[int] = set()
    for part in spec.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            a, b = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise CagetrackError(f"bad vehicle list {spec!r}: expected ids and ranges, e.g. 1-126 or 1,3,5") from None
        if not 1 <= a <= b <= 254 or _holds_cage(a, b):
            raise CagetrackError(f"bad vehicle range {part!r} in {spec!r}: vehicle ids are 1..254 without "
                                 "100 (the cage sensor) and 255 (the ground station)")
        out.update(range(a, b + 1))
    return frozenset(out)


def _holds_cage(a: int, b: int) -> bool:
    """Whether ``a..b`` holds the cage sensor's system id (never a vehicle)."""
    return a <= CAGE_SYSID <= b


def fleet_keys(vehicles: frozenset[int] | None, direction: str) -> list[str]:
    """Zenoh key expressions of the vehicles' streams in ``direction``: one per vehicle, or ``*`` for all."""
    if vehicles is None:
        return [f"cagetrack/*/mavlink/{direction}"]
    return [f"cagetrack/{s}/mavlink/{direction}" for s in sorted(vehicles)]


class ZenohFleetLink(FleetLink):
    """The same over Zenoh: every vehicle's ``cagetrack/<sysid>/mavlink/veh2gcs``, answers on its ``gcs2veh``.

    ``zenoh:ENDPOINT[?listen=0|1]``: by default a peer listening on the endpoint (as the
    ground station is); ``?listen=0`` connects as a client to a listening ground station or
    a router, so an operator command can run beside a recording ground station.

    ``vehicles``: subscribe to these vehicles' keys only (one key expression each), so that
    several ground stations share a fleet through a router, each taking its part: the router
    sends a station only the samples its key expressions match. ``cage``: also take each
    vehicle's ``cage2gcs`` (the cage sensor, attributed to the vehicle its key names) and hand
    those frames to ``on_cage(msg, vehicle)``.
    """

    def __init__(self, conn: str, on_frame: Any = None, vehicles: frozenset[int] | None = None,
                 cage: bool = False) -> None:
        import queue

        from cagetrack.link import ZenohSession, parse

        self._init_common(on_frame)
        spec = parse(conn, listen_default=True)
        if spec.kind != "zenoh":
            raise CagetrackError(f"not a zenoh connection string: {conn!r}")
        self._q: queue.Queue[tuple[bytes, Any]] = queue.Queue()
        self.zs = ZenohSession.get(spec.endpoints, spec.listen, "gcs")  # operator commands act as the station
        self._pubs: dict[int, Any] = {}

        def on_sample(sample: Any) -> None:
            parts = str(sample.key_expr).split("/")
            who: Any = parts[1] if len(parts) > 1 else None
            if len(parts) > 3 and parts[3] == "cage2gcs" and parts[1].isdigit():
                who = ("cage", int(parts[1]))  # the cage sensor's frame: its key names the vehicle
            self._q.put((bytes(sample.payload.to_bytes()), who))

        keys = fleet_keys(vehicles, "veh2gcs") + (fleet_keys(vehicles, "cage2gcs") if cage else [])
        self.subs: list[Any] = []
        try:
            for k in keys:
                self.subs.append(self.zs.session.declare_subscriber(k, on_sample))
        except Exception as exc:
            for sub in self.subs:
                sub.undeclare()
            self.zs.release()
            raise CagetrackError(f"cannot subscribe on {conn}: {exc}") from exc
        self.sub = self.subs[0]

    def _next_datagram(self, timeout_s: float) -> tuple[bytes, Any] | None:
        import queue

        try:
            return self._q.get(timeout=max(0.001, timeout_s))
        except queue.Empty:
            return None

    def _poll_datagram(self) -> tuple[bytes, Any] | None:
        import queue

        try:
            return self._q.get_nowait()
        except queue.Empty:
            return None

    def _send_bytes(self, sysid: int, buf: bytes) -> None:
        from cagetrack.link import key

        pub = self._pubs.get(sysid)
        if pub is None:
            pub = self._pubs[sysid] = self.zs.session.declare_publisher(key(sysid, "gcs2veh"))
        pub.put(buf)

    def close(self) -> None:
        """Undeclare and release the session."""
        try:
            for sub in self.subs:
                sub.undeclare()
            for p in self._pubs.values():
                p.undeclare()
        except Exception:  # the session may already be closing
            pass
        self.zs.release()


def open_fleet_link(conn: str, on_frame: Any = None, signed: bool = True, vehicles: frozenset[int] | None = None,
                    cage: bool = False) -> FleetLink:
    """A :class:`FleetLink` (``udpin:``/``udp:``) or :class:`ZenohFleetLink` (``zenoh:``).

    ``signed``: sign with the key file ``$CAGETRACK_SIGNING_KEY`` names, if it names one.
    ``vehicles``, ``cage``: over Zenoh, subscribe to these vehicles only, and to their cage
    sensors (see :class:`ZenohFleetLink`); over UDP every sender reaches the socket (the caller filters).
    """
    key_path = os.environ.get(KEY_ENV) if signed else None
    state = sg.SigningState(sg.read_key_file(Path(key_path))) if key_path else None  # before binding: a bad key fails
    link = ZenohFleetLink(conn, on_frame, vehicles, cage) if conn.startswith("zenoh:") else FleetLink(conn, on_frame)
    if state is not None:
        link.enable_signing(state)
    return link
