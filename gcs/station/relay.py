"""The cage relay: the ship's cage sensor readings become the vehicle's cage-depth setpoints.

LOCAL_POSITION_NED from the cage sensor (system :data:`cagetrack.messages.CAGE_SYSID`, component
:data:`cagetrack.messages.CAGE_COMPID`; any other sender's frame is refused and counted, :attr:`CageRelay.foreign`) is
sent on to the vehicle as SET_POSITION_TARGET_LOCAL_NED, z and vz as measured and stamped
with the time of the measurement (so the vehicle can tell a late setpoint from a fresh one).
A reading that does not decode (not finite, wrong frame) is refused and never passed on.
Used by the ground station's node and by the operator's ``cagetrack gcs setpoint relay``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError


class CageRelay:
    """Cage sensor frames in, the vehicle's setpoints out.

    Parameters
    ----------
    vehicle_sysid : int
        The vehicle the cage belongs to (the sensor does not say).
    send : callable(msg)
        Sends a setpoint to the vehicle.
    on_refused : callable(str)
        Told why a reading was refused (``cage sensor reading refused: ...``).
    cage_id : (int, int)
        The cage sensor's system and component id: readings only from it.

    Attributes
    ----------
    relayed, refused : int
        Readings passed on / refused so far.
    foreign : dict of str to int
        Frames on the cage link from a sender not the cage sensor, per message type (bounded by the dialect).
    """

    def __init__(self, vehicle_sysid: int, send: Callable[[Any], None], on_refused: Callable[[str], None],
                 cage_id: tuple[int, int] = (mm.CAGE_SYSID, mm.CAGE_COMPID)) -> None:
        self.vehicle = vehicle_sysid
        self.send = send
        self.on_refused = on_refused
        self.cage_id = cage_id
        self.relayed = 0
        self.refused = 0
        self.foreign: dict[str, int] = {}

    def from_cage(self, msg: Any) -> bool:
        """Whether ``msg`` comes from the cage sensor."""
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self.cage_id

    def feed(self, msg: Any) -> bool:
        """Relay ``msg`` if it is a cage sensor reading; True if a setpoint went out."""
        if not self.from_cage(msg):
            kind = msg.get_type()
            self.foreign[kind] = self.foreign.get(kind, 0) + 1
            src = f"system {msg.get_srcSystem()} component {msg.get_srcComponent()}"
            self.on_refused(f"cage link: {kind} from {src} refused: not the cage sensor "
                            f"({self.cage_id[0]}/{self.cage_id[1]})")
            return False
        if msg.get_type() != "LOCAL_POSITION_NED":
            return False
        try:
            sp = mm.decode_setpoint(msg)
        except CagetrackError as exc:
            self.refused += 1
            self.on_refused(f"cage sensor reading refused: {exc}")
            return False
        self.send(mm.setpoint_msg(self.vehicle, sp.depth_m, sp.rate_m_s, sp.stamp_s))
        self.relayed += 1
        return True
