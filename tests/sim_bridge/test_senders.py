"""The sim bridge takes the planes only from the vehicle: an actuator command from anyone else is refused."""

from __future__ import annotations

import time

from cagetrack import messages as mm
from cagetrack.link import Inbox, Received, open_links
from cagetrack.scenario import load_scenario
from gcs.station.launch import free_port
from sim_bridge.node import SimNode
from tests.protocol.conftest import sent_by


def test_actuator_commands_from_anyone_but_the_vehicle_are_refused_never_applied():
    """HIL_ACTUATOR_CONTROLS for step 0 from system 200 and from component 99 of the vehicle's system are counted
    and never kept; the vehicle's own (1/1) is the reply for step 0."""
    inbox = Inbox(("hil", "cage"))
    links = open_links("sim", f"udp:127.0.0.1:{free_port(13)}", inbox,
                       {"hil": (1, mm.SIM_COMPID), "cage": (mm.CAGE_SYSID, mm.CAGE_COMPID)})
    try:
        node = SimNode(links, inbox, load_scenario("sea-trial"))
        for src, planes in (((200, 1), 0.4), ((1, 99), -0.4), ((1, 1), 0.1)):
            inbox.put(Received("hil", sent_by(mm.actuator_msg(0, planes), *src), time.time()))
        node._pump(0.0)
        assert node.foreign == {"HIL_ACTUATOR_CONTROLS": 2}
        assert list(node.replies) == [0] and abs(node.replies[0][0] - 0.1) < 1e-6
    finally:
        for link in links.values():
            link.close()
