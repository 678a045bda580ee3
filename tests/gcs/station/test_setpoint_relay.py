"""`cagetrack gcs setpoint relay` passes the cage sensor on to the vehicle, refusing non-finite readings."""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from cagetrack import messages as mm
from gcs.station.launch import free_port
from tests.conftest import REPO


def _three_then_three_and_a_half(got: list) -> bool:
    """A 3.0 m setpoint and a later 3.5 m one: the NaN sent between them reached the relay (loopback UDP keeps
    order)."""
    depths = [round(m.z, 3) for m in got]
    return 3.0 in depths and 3.5 in depths[depths.index(3.0):]


@pytest.mark.timeout(300)
def test_relay_forwards_finite_cage_readings_only():
    """A NaN cage depth is refused with a message; the finite readings around it reach the vehicle as setpoints."""
    ground, cage = free_port(), free_port()
    vehicle_mav, cage_mav = mm.new_mav(1, mm.VEHICLE_COMPID), mm.new_mav(mm.CAGE_SYSID, 1)
    # no --seconds: the relay runs until told to stop (Ctrl-C), once what is checked has happened
    relay = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "gcs", "setpoint", "relay", "--vehicle", "1",
                              "--listen", f"udpin:127.0.0.1:{ground}", "--cage", f"udpin:127.0.0.1:{cage}",
                              "--wait", "120"], cwd=REPO, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    got: list = []
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as veh, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sensor:
            veh.settimeout(0.1)
            end = time.monotonic() + 180.0  # a guard against a hang only; the loop ends on the condition
            sent = 0
            while not _three_then_three_and_a_half(got) and relay.poll() is None:
                assert time.monotonic() < end, f"waited 180 s (a guard) for relayed setpoints; got {len(got)}"
                veh.sendto(mm.heartbeat_vehicle(mm.Mode.MISSION).pack(vehicle_mav), ("127.0.0.1", ground))
                # 3.0 m, NaN, 3.5 m, over and over: the relay is up once the first setpoints arrive
                depth = (3.0, math.nan, 3.5)[sent % 3]
                pos = mavlink.MAVLink_local_position_ned_message(100 * sent, 0.0, 0.0, depth, 0.0, 0.0, 0.0)
                sensor.sendto(pos.pack(cage_mav), ("127.0.0.1", cage))
                sent += 1
                try:
                    while True:
                        data, _ = veh.recvfrom(4096)
                        got += [m for m in (vehicle_mav.parse_buffer(data) or [])
                                if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
                except TimeoutError:
                    pass
        if relay.poll() is None:
            relay.send_signal(signal.SIGINT)  # Ctrl-C: the relay stops and reports
        out, err = relay.communicate(timeout=60)
    finally:
        if relay.poll() is None:
            relay.kill()
            relay.communicate()
    assert relay.returncode == 0, err
    depths = {round(m.z, 3) for m in got}
    assert depths == {3.0, 3.5}, depths  # both finite readings relayed, no NaN among them
    assert "cage sensor reading refused" in err
    assert "setpoints sent to vehicle 1 (relay)" in out  # it stopped on Ctrl-C and reported, not crashed
