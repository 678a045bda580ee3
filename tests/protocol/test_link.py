"""Transports: frames cross UDP and Zenoh on loopback; bad frames are counted, not fatal."""

from __future__ import annotations

import socket
import time

import pytest

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError
from cagetrack.link import Inbox, open_link, open_links, parse, plan_links


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(inbox: Inbox, kind: str, timeout_s: float = 5.0):
    end = time.time() + timeout_s
    while time.time() < end:
        r = inbox.get(0.1)
        if r is not None and r.msg.get_type() == kind:
            return r
    return None


@pytest.fixture(params=["udp", "zenoh"])
def pair(request):
    """A ground station's and a vehicle's links on one transport."""
    port = _free_port()
    tr = f"udp:127.0.0.1:{port - 20 if port > 20000 else port}" if request.param == "udp" else \
        f"zenoh:tcp/127.0.0.1:{port}"
    gi, ai = Inbox(), Inbox()
    g = open_links("gcs", tr, gi, {"ground": (255, 190), "cage": (255, 190)})
    a = open_links("agent", tr, ai, {"ground": (1, 1), "hil": (1, 1)})
    yield g, gi, a, ai
    for link in [*g.values(), *a.values()]:
        link.close()


def test_frames_cross_both_ways(pair):
    """A heartbeat reaches the ground station and its setpoint reaches the vehicle."""
    g, gi, a, ai = pair
    r = None
    for _ in range(30):  # zenoh needs a moment to connect; udpin learns its peer from this
        a["ground"].send(mm.heartbeat_vehicle(mm.Mode.MISSION))
        r = _wait(gi, "HEARTBEAT", 0.2)
        if r:
            break
    assert r is not None and r.msg.get_srcSystem() == 1 and r.msg.custom_mode == 3
    g["ground"].send(mm.setpoint_msg(1, 3.25, 0.0, 1.5))
    sp = _wait(ai, "SET_POSITION_TARGET_LOCAL_NED")
    assert sp is not None and mm.decode_setpoint(sp.msg).depth_m == 3.25


def test_garbage_is_counted_and_link_keeps_working(pair):
    """Bad CRC, truncation and an unknown id count as bad frames; the next good one parses."""
    g, gi, a, ai = pair
    for _ in range(30):
        a["ground"].send(mm.heartbeat_vehicle(mm.Mode.MISSION))
        if _wait(gi, "HEARTBEAT", 0.2):
            break
    good = mm.heartbeat_vehicle(mm.Mode.SURFACE).pack(mm.new_mav(1, 1))
    crc = bytearray(good)
    crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = b"\xf0\xf0\x00"
    for raw in (bytes(crc), good[:7], bytes(unknown), b"\x00\x01garbage"):
        a["ground"].write(raw)
    a["ground"].write(good)
    r = _wait(gi, "HEARTBEAT")
    assert r is not None and r.msg.custom_mode == int(mm.Mode.SURFACE)
    assert g["ground"].bad_frames >= 4


def test_connection_strings():
    """udp/udpin/udpout/zenoh parse; the UDP plan puts ground, cage and HIL on P, P+1, P+10."""
    assert parse("udp:127.0.0.1:14550").kind == "udpin"
    assert parse("udpout:127.0.0.1:14550").port == 14550
    z = parse("zenoh:tcp/127.0.0.1:7447?listen=1")
    assert z.listen and z.endpoints == ("tcp/127.0.0.1:7447",)
    plan = plan_links("sim", "udp:127.0.0.1:14550")
    assert (plan["hil"].kind, plan["hil"].port, plan["cage"].port) == ("udpout", 14560, 14551)
    zplan = plan_links("agent", "zenoh:tcp/127.0.0.1:7447", 3)
    assert zplan["ground"].pub_key == "cagetrack/3/mavlink/veh2gcs"
    for bad in ("tcp:1.2.3.4:5", "udp:127.0.0.1:x", "zenoh:", "zenoh:tcp/127.0.0.1:1?mode=x"):
        with pytest.raises(CagetrackError):
            parse(bad)


def test_unknown_id_frames_do_not_take_over_a_udpin_peer():
    """A datagram of only unknown-id frames is counted bad and never becomes the udpin link's peer; the real peer
    that speaks next is answered (and, while it talks, the kernel turns other senders away: tests/cagetrack)."""
    port = _free_port()
    inbox = Inbox()
    link = open_link("ground", parse(f"udpin:127.0.0.1:{port}"), inbox, 1, 1)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
            peer.settimeout(5.0)
            unknown = bytearray(mm.heartbeat_vehicle(mm.Mode.MISSION).pack(mm.new_mav(7, 1)))
            unknown[7:10] = b"\xf0\xf0\x00"  # message id 0x00f0f0: not in common
            intruder.sendto(bytes(unknown), ("127.0.0.1", port))
            end = time.time() + 5.0
            while link.bad_frames == 0 and time.time() < end:
                inbox.get(0.1)
            assert link.bad_frames == 1 and link.peer is None
            peer.sendto(mm.heartbeat_vehicle(mm.Mode.MISSION).pack(mm.new_mav(255, 190)), ("127.0.0.1", port))
            assert _wait(inbox, "HEARTBEAT") is not None
            link.send(mm.heartbeat_vehicle(mm.Mode.SURFACE))
            data, _ = peer.recvfrom(4096)  # the real peer gets the answer
            assert data
    finally:
        link.close()


def test_frames_sent_together_share_one_datagram_that_pymavlink_reads_whole():
    """send_all puts a step's frames in one datagram (pymavlink parses all three from it); with a link fault
    configured each frame travels alone, so the fault acts on frames."""
    from cagetrack.faults import Fault
    from cagetrack.impair import Impairment

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5.0)
        link = open_link("hil", parse(f"udpout:127.0.0.1:{rx.getsockname()[1]}"), Inbox(), 1, mm.SIM_COMPID)
        try:
            link.send_all(mm.hil_sensor_msgs(1.0, 3.0, 0.01, 0.0, 0.0))
            data, _ = rx.recvfrom(65535)
            msgs = mm.new_mav(255, 190).parse_buffer(data)
            assert [m.get_type() for m in msgs] == list(mm.HIL_STEP_MESSAGES)
            link.impair = Impairment([Fault("link_latency", 100.0, 1.0, link="hil", value=0.0)], lambda: 0.0)
            link.send_all(mm.hil_sensor_msgs(1.125, 3.0, 0.01, 0.0, 0.0))
            sizes = [len(mm.new_mav(255, 190).parse_buffer(rx.recvfrom(65535)[0])) for _ in range(3)]
            assert sizes == [1, 1, 1]
        finally:
            link.close()


def test_a_sensor_frame_is_handed_out_before_a_backlog_waiting_in_the_ground_socket():
    """With 300 ground datagrams unread in the kernel and then one sensor datagram, the next frame the inbox hands
    out is the sensor one: each wait reads every link before serving, and no reader thread is started."""
    import threading

    port = _free_port()
    threads = threading.active_count()
    inbox = Inbox(("hil", "ground"))
    ground = open_link("ground", parse(f"udpin:127.0.0.1:{port}"), inbox, 1, 1)
    hil = open_link("hil", parse(f"udpin:127.0.0.1:{port + 1}"), inbox, 1, 1)
    try:
        assert threading.active_count() == threads
        enc = mm.new_mav(255, 190)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for i in range(300):
                tx.sendto(bytes(mm.heartbeat_other(i % 100).pack(enc)), ("127.0.0.1", port))
            tx.sendto(bytes(mm.heartbeat_other(7).pack(mm.new_mav(1, mm.SIM_COMPID))), ("127.0.0.1", port + 1))
            time.sleep(0.2)  # all in the kernel's buffers before the first read
            first = inbox.get(5.0)
            assert first is not None and first.link == "hil"
            got = 1 + sum(1 for _ in iter(lambda: inbox.get(0.5), None))
            assert got == 301 and ground.rx_frames == 300
    finally:
        ground.close()
        hil.close()
