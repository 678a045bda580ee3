"""The cage relay: the ship's cage sensor readings become the vehicle's cage-depth setpoints.

LOCAL_POSITION_NED from the cage sensor (system :data:`cagetrack.messages.CAGE_SYSID`) is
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

    Attributes
    ----------
    relayed, refused : int
        Readings passed on / refused so far.
    """

    def __init__(self, vehicle_sysid: int, send: Callable[[Any], None], on_refused: Callable[[str], None]) -> None:
        self.vehicle = vehicle_sysid
        self.send = send
        self.on_refused = on_refused
        self.relayed = 0
        self.refused = 0

    def feed(self, msg: Any) -> bool:
        """Relay ``msg`` if it is a cage sensor reading; True if a setpoint went out."""
        if msg.get_type() != "LOCAL_POSITION_NED" or msg.get_srcSystem() != mm.CAGE_SYSID:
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
