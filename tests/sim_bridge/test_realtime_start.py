"""Real time's start: the sim bridge's wall clock starts once the vehicle is heard, not while it still starts up.

A :class:`sim_bridge.node.SimNode` flies a short scenario in real time over real UDP sockets against a fake
vehicle (mavutil) that comes up late, as an agent still importing does.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from cagetrack import messages as mm
from cagetrack.link import Inbox, open_links
from cagetrack.modes import Mode
from cagetrack.node import StopFlag
from cagetrack.scenario import load_scenario
from gcs.station.launch import free_port
from sim_bridge.node import SimNode


class LateVehicle:
    """Binds the HIL port only after ``up_after_s``; then sends its heartbeat once a second (as the agent does
    on the hil link) and answers each HIL_SENSOR with planes 0.1 rad; ``speaks`` False: never says anything."""

    def __init__(self, port: int, up_after_s: float, speaks: bool = True) -> None:
        self.port, self.up_after_s, self.speaks = port, up_after_s, speaks
        self.answered: list[int] = []
        self.up_wall = float("inf")
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        time.sleep(self.up_after_s)
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", source_system=1, source_component=1)
        self.up_wall = time.monotonic()
        last_hb = 0.0
        try:
            while not self.stop.is_set():
                if self.speaks and time.monotonic() - last_hb > 1.0 and conn.last_address is not None:
                    conn.mav.send(mm.heartbeat_vehicle(Mode.DEPTH_HOLD))
                    last_hb = time.monotonic()
                m = conn.recv_match(blocking=True, timeout=0.02)
                if self.speaks and m is not None and m.get_type() == "HIL_SENSOR":
                    conn.mav.send(mm.actuator_msg(m.time_usec, 0.1))
                    self.answered.append(m.time_usec)
        finally:
            conn.close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)


def fly(tmp_path: Path, up_after_s: float, speaks: bool = True, vehicle_wait_s: float = 5.0
        ) -> tuple[int, SimNode, LateVehicle, float]:
    p = tmp_path / "short.toml"
    p.write_text('[scenario]\nname = "short"\nduration_s = 1.0\n[vehicle]\ninitial_depth_m = 2.0\n'
                 '[control]\nmode = "depth_hold"\n')
    sc = load_scenario(str(p))
    base = free_port(13)
    veh = LateVehicle(base + 10, up_after_s, speaks)
    inbox = Inbox(("hil", "cage"))
    links = open_links("sim", f"udp:127.0.0.1:{base}", inbox,
                       {"hil": (1, mm.SIM_COMPID), "cage": (mm.CAGE_SYSID, mm.CAGE_COMPID)})
    node = SimNode(links, inbox, sc, lockstep=False, vehicle_wait_s=vehicle_wait_s)
    t0 = time.monotonic()
    try:
        code = node.run(StopFlag())
    finally:
        for lk in links.values():
            lk.close()
        veh.close()
    return code, node, veh, t0


@pytest.mark.timeout(60)
def test_a_vehicle_coming_up_late_misses_no_step(tmp_path):
    """The vehicle binds its port 1.5 s after the sim bridge starts: every step of the 8 is answered in time
    (no late step, the vehicle's planes applied from step 0), and step 0 was answered after the vehicle came up.
    (The wait is 20 s, not the default 5 s: on a loaded machine the test's own thread can be that slow to bind.)"""
    code, node, veh, t0 = fly(tmp_path, up_after_s=1.5, vehicle_wait_s=20.0)
    assert code == 0
    assert node.vehicle_heard, f"vehicle up {veh.up_wall - t0:.2f} s after the start, never heard"
    tr = node.trace.build()
    assert not np.any(np.asarray(tr["late"], dtype=bool)), (tr["late"], f"vehicle up at {veh.up_wall - t0:.2f} s")
    assert np.allclose(np.asarray(tr["planes_rad"], dtype=float), 0.1, atol=1e-6)
    assert veh.answered[:8] == [mm.us(k * 0.125) for k in range(8)]


@pytest.mark.timeout(60)
def test_a_vehicle_that_never_speaks_is_flown_without_after_the_wait(tmp_path):
    """A vehicle that never answers (nor sends a heartbeat): after vehicle_wait_s the sim bridge flies anyway,
    every step late and the planes held at 0, and exits 0."""
    code, node, _, t0 = fly(tmp_path, up_after_s=0.0, speaks=False, vehicle_wait_s=0.5)
    assert code == 0
    tr = node.trace.build()
    assert np.all(np.asarray(tr["late"], dtype=bool)) and len(tr["late"]) == 8
    assert np.all(np.asarray(tr["planes_rad"], dtype=float) == 0.0)
    assert time.monotonic() - t0 >= 0.5 + 1.0 - 0.05  # the wait, then the 8 steps on the wall clock
