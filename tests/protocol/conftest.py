"""Shared for protocol tests: a real-time vehicle (agent + sim bridge) with mavutil as its ground station."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink import mavutil

from cagetrack import messages as mm
from gcs.station.launch import free_port, start_system, transport_string


def accepts_tcp(port: int) -> bool:
    """Whether something accepts TCP connections on loopback ``port`` (a router listening)."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def sent_by(msg, sysid: int, compid: int):
    """``msg`` as it arrives from ``(sysid, compid)``: packed, so that its header names the sender (the nodes obey
    only the senders allowed on each link)."""
    msg.pack(mm.new_mav(sysid, compid))
    return msg


def from_sim(msg):
    """``msg`` as the sim bridge sends it (the vehicle's system, component 220)."""
    return sent_by(msg, mm.VEHICLE_SYSID, mm.SIM_COMPID)


def from_gcs(msg):
    """``msg`` as the bundled ground station sends it (255, 190)."""
    return sent_by(msg, mm.GCS_SYSID, mm.GCS_COMPID)


def recv(m, types, timeout_s=5.0, cond=lambda msg: True):
    """The first message of ``types`` for which ``cond`` holds within ``timeout_s``; None if none."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = m.recv_match(type=types, blocking=True, timeout=0.2)
        if msg is not None and cond(msg):
            return msg
    return None


class Capture:
    """A link that keeps what the node sends."""

    def __init__(self) -> None:
        self.sent: list = []

    def send(self, msg) -> None:
        self.sent.append(msg)

    def send_all(self, msgs) -> None:
        self.sent.extend(msgs)


@pytest.fixture
def mavutil_ground(tmp_path, systems):
    """Agent + sim bridge in real time; the agent's ground link points at a mavutil udpin: (conn, system)."""
    port = free_port()
    system = start_system(transport_string("udp"), tmp_path, "sea-trial", realtime=True, gcs=False,
                          agent_args=("--ground", f"udpout:127.0.0.1:{port}"))
    systems.append(system)
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    yield m, system
    m.close()
