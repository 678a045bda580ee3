"""The inbox: per-link bounded queues served in a priority order; bad frames counted by kind, never queued."""

from __future__ import annotations

import threading
import time

from cagetrack import messages as mm
from cagetrack.link import Inbox, Link, Received


def _r(link: str, i: int = 0) -> Received:
    return Received(link, mm.heartbeat_other(i), float(i))


def test_a_full_queue_drops_the_new_frame_and_counts_it_per_link():
    """Past maxlen a link's frames are dropped and counted for that link only; the other link still queues."""
    inbox = Inbox(("hil", "ground"), maxlen=3)
    kept = [inbox.put(_r("ground", i)) for i in range(5)]
    assert kept == [True, True, True, False, False]
    assert inbox.dropped == {"hil": 0, "ground": 2}
    assert inbox.put(_r("hil"))
    got = [inbox.get(0.0) for _ in range(5)]
    assert [g.link if g else None for g in got] == ["hil", "ground", "ground", "ground", None]
    assert [g.t_wall for g in got[1:4]] == [0.0, 1.0, 2.0]  # the first three, in order: the late ones dropped


def test_sensor_frames_are_served_before_a_backlog_of_ground_frames():
    """With 500 ground frames waiting, a sensor frame that arrives after them is the next one handed out."""
    inbox = Inbox(("hil", "ground"))
    for i in range(500):
        inbox.put(_r("ground", i))
    inbox.put(_r("hil", 9))
    first = inbox.get(0.0)
    assert first is not None and first.link == "hil"
    assert inbox.queued("ground") == 500 and len(inbox) == 500


def test_links_not_in_the_priority_order_come_after_it():
    """A link the order does not name is served after the named ones, and counted like them."""
    inbox = Inbox(("hil",), maxlen=1)
    inbox.put(_r("other"))
    inbox.put(_r("other"))
    inbox.put(_r("hil"))
    assert [inbox.get(0.0).link, inbox.get(0.0).link] == ["hil", "other"]
    assert inbox.dropped["other"] == 1


def test_get_waits_for_a_frame_from_another_thread():
    """A waiting get returns the frame a reader thread puts, and None once the timeout passes with nothing."""
    inbox = Inbox(("hil", "ground"))
    t = threading.Timer(0.05, lambda: inbox.put(_r("ground", 1)))
    t.start()
    r = inbox.get(10.0)  # a guard; returns as soon as the frame is in
    t.join()
    assert r is not None and r.link == "ground"
    assert inbox.get(0.01) is None


def test_bad_frames_are_counted_by_kind_on_their_link_and_never_queued():
    """Garbage, a bad CRC, a truncated frame and an unknown id: one count each, nothing queued; a good frame is."""
    inbox = Inbox(("hil", "ground"))
    link = Link("ground", inbox, 1, 1)
    good = bytes(mm.heartbeat_other(2).pack(mm.new_mav(255, 190)))
    crc = bytearray(good)
    crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = b"\x39\x30\x00"  # message id 12345
    for raw in (b"\x00\x01garbage", bytes(crc), good[:9], bytes(unknown)):
        assert link._deliver(raw) == 0
    assert len(inbox) == 0
    assert {k: n for k, n in link.bad_by_kind.items() if n} == {"bad_prefix": 1, "bad_crc": 1, "truncated": 1,
                                                                "unknown_id": 1}
    assert "CRC" in link.last_bad["bad_crc"] and "12345" in link.last_bad["unknown_id"]
    assert link._deliver(good) == 1 and inbox.get(0.0).msg.type == 2


def test_a_full_inbox_drops_what_the_link_parsed_and_counts_it():
    """Frames a link parses while its queue is full are counted in the inbox's drops, not lost silently."""
    inbox = Inbox(("ground",), maxlen=4)
    link = Link("ground", inbox, 1, 1)
    frame = bytes(mm.heartbeat_other(2).pack(mm.new_mav(255, 190)))
    for _ in range(10):
        link._deliver(frame)
    assert link.rx_frames == 10 and len(inbox) == 4 and inbox.dropped["ground"] == 6


def test_a_second_sender_does_not_take_over_a_live_udpin_peer():
    """Valid frames from an intruder while the peer talks: none is taken and the replies still go to the peer."""
    import socket

    from cagetrack.link import open_link, parse
    from gcs.station.launch import free_port

    port = free_port()
    inbox = Inbox(("ground",))
    link = open_link("ground", parse(f"udpin:127.0.0.1:{port}"), inbox, 1, 1)
    hb = bytes(mm.heartbeat_other(6).pack(mm.new_mav(255, 190)))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
            peer.settimeout(5.0)
            peer.sendto(hb, ("127.0.0.1", port))
            assert inbox.get(5.0) is not None
            for _ in range(20):
                intruder.sendto(hb, ("127.0.0.1", port))
            peer.sendto(bytes(mm.heartbeat_other(7).pack(mm.new_mav(255, 190))), ("127.0.0.1", port))
            r = inbox.get(5.0)
            assert r is not None and r.msg.type == 7 and link.rx_frames == 2  # the intruder's 20: none
            link.send(mm.heartbeat_other(2))
            data, _ = peer.recvfrom(4096)  # the peer, not the intruder, gets the answer
            assert data
    finally:
        link.close()


def test_a_live_udpin_peer_shuts_other_senders_out_and_a_silent_one_lets_them_in(monkeypatch):
    """While the peer talks, another sender's datagrams never arrive; after the peer's silence they do."""
    import socket

    from cagetrack.link import UdpLink, open_link, parse
    from gcs.station.launch import free_port

    monkeypatch.setattr(UdpLink, "PEER_HOLD_S", 0.5)
    port = free_port()
    inbox = Inbox(("ground",))
    link = open_link("ground", parse(f"udpin:127.0.0.1:{port}"), inbox, 1, 1)
    hb = bytes(mm.heartbeat_other(6).pack(mm.new_mav(255, 190)))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            peer.sendto(hb, ("127.0.0.1", port))
            assert inbox.get(5.0) is not None
            for _ in range(50):
                other.sendto(b"\x00garbage", ("127.0.0.1", port))
            peer.sendto(hb, ("127.0.0.1", port))
            assert inbox.get(5.0) is not None  # the peer's frame, after the other's datagrams
            assert link.bad_frames == 0  # the kernel turned the others away
            end = time.monotonic() + 10.0  # a guard; the hold is 0.5 s
            while link.bad_frames == 0 and time.monotonic() < end:
                other.sendto(b"\x00garbage", ("127.0.0.1", port))
                inbox.get(0.1)  # the links are read by whoever waits on the inbox
            assert link.bad_frames > 0
    finally:
        link.close()


def test_a_udpin_peer_filter_keeps_a_strangers_valid_frames_from_taking_the_link():
    """With a peer filter (the node's "who may send"), a stranger talking first never becomes the peer: the
    expected sender's first frame does, and the replies go to it, not to the stranger."""
    import socket

    from cagetrack.link import open_link, parse
    from gcs.station.launch import free_port

    port = free_port()
    inbox = Inbox(("hil",))
    link = open_link("hil", parse(f"udpin:127.0.0.1:{port}"), inbox, 1, 1)
    link.peer_filter = lambda m: (m.get_srcSystem(), m.get_srcComponent()) == (1, mm.SIM_COMPID)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sim, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
            sim.settimeout(5.0)
            stranger.settimeout(0.5)
            for _ in range(20):
                stranger.sendto(bytes(mm.heartbeat_other(6).pack(mm.new_mav(200, mm.SIM_COMPID))), ("127.0.0.1", port))
            while inbox.get(0.5) is not None:  # delivered (the node refuses them), never the peer
                pass
            assert link.peer is None
            sim.sendto(bytes(mm.heartbeat_other(7).pack(mm.new_mav(1, mm.SIM_COMPID))), ("127.0.0.1", port))
            assert inbox.get(5.0) is not None
            assert link.peer is not None and link.peer[1] == sim.getsockname()[1]
            link.send(mm.heartbeat_other(2))
            assert sim.recvfrom(4096)[0]
            try:
                stranger.recvfrom(4096)
                raise AssertionError("the stranger got the reply")
            except TimeoutError:
                pass
    finally:
        link.close()
