"""`cagetrack gcs setpoint relay` passes the cage sensor on to the vehicle, refusing non-finite readings."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from cagetrack import messages as mm
from gcs.station.launch import free_port
from tests.conftest import REPO


@pytest.mark.timeout(90)
def test_relay_forwards_finite_cage_readings_only():
    """A NaN cage depth is refused with a message; the finite readings around it reach the vehicle as setpoints."""
    ground, cage = free_port(), free_port()
    vehicle_mav, cage_mav = mm.new_mav(1, mm.VEHICLE_COMPID), mm.new_mav(mm.CAGE_SYSID, 1)
    relay = subprocess.Popen([sys.executable, "-m", "cagetrack.app", "gcs", "setpoint", "relay", "--vehicle", "1",
                              "--listen", f"udpin:127.0.0.1:{ground}", "--cage", f"udpin:127.0.0.1:{cage}",
                              "--seconds", "6", "--wait", "20"], cwd=REPO, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    got: list = []
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as veh, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sensor:
            veh.settimeout(0.1)
            end = time.monotonic() + 15.0
            sent = 0
            while time.monotonic() < end and relay.poll() is None:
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
        out, err = relay.communicate(timeout=30)
    finally:
        if relay.poll() is None:
            relay.kill()
            relay.communicate()
    assert relay.returncode == 0, err
    depths = {round(m.z, 3) for m in got}
    assert depths == {3.0, 3.5}, depths  # both finite readings relayed, no NaN among them
    assert "cage sensor reading refused" in err
