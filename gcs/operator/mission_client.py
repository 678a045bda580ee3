"""The sender side of MAVLink's mission upload, as a state machine that is fed frames and says what to send.

Protocol (https://mavlink.io/en/services/mission.html, upload): we send MISSION_COUNT; the
vehicle asks for each item with MISSION_REQUEST_INT (or the deprecated MISSION_REQUEST),
answered with MISSION_ITEM_INT; it ends the transfer with MISSION_ACK (accepted or the
reason it refused). When nothing comes for ``timeout_s`` after our last frame, that frame
is sent again, up to ``retries`` times; then the upload has timed out.

No sockets and no clock of its own: the ground station's node feeds it frames from its
event loop (non-blocking), the operator's ``missions upload`` drives it in a blocking loop
(:func:`gcs.operator.vehicle_ops.mission_upload`). Both call :meth:`MissionUpload.poll`
for the time-outs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from cagetrack import messages as mm
from cagetrack.mission import MissionItem, item_msg

mav = mm.mav
REQUESTS = ("MISSION_REQUEST_INT", "MISSION_REQUEST")
TIMEOUT_S = 1.5
RETRIES = 5


def mission_result_name(result: int) -> str:
    """The MAV_MISSION_RESULT name of ``result`` (its number if it has none)."""
    entry = mav.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


class MissionUpload:
    """One mission upload to one vehicle.

    Parameters
    ----------
    target_system, target_component : int
        The vehicle.
    items : sequence of MissionItem
        The mission, item ``seq`` = its index.
    timeout_s : float
        Wait this long (s) for an answer to our last frame before sending it again.
    retries : int
        Resends of one frame before giving up.
    source : (int, int)
        This station's system and component id: the vehicle's frames addressed to anyone else (its DENIED to a
        stranger meddling with the upload) are not ours.

    Attributes
    ----------
    finished : bool
        The upload is over: acknowledged (:attr:`result` set) or timed out (:attr:`result` None).
    result : int or None
        MAV_MISSION_RESULT of the vehicle's MISSION_ACK.
    retries_used : int
        Resends of the current frame so far.
    """

    def __init__(self, target_system: int, items: Sequence[MissionItem],
                 target_component: int = mm.VEHICLE_COMPID, timeout_s: float = TIMEOUT_S,
                 retries: int = RETRIES, source: tuple[int, int] = (mm.GCS_SYSID, mm.GCS_COMPID)) -> None:
        self.target_system = target_system
        self.source = source
        self.target_component = target_component
        self.items = list(items)
        self.timeout_s = timeout_s
        self.retries = retries
        self.finished = False
        self.result: int | None = None
        self.retries_used = 0
        self.items_sent = 0  # highest item seq sent + 1: progress
        self._last: Any = None
        self._last_sent_s = 0.0

    @property
    def accepted(self) -> bool:
        """The vehicle acknowledged the mission with MAV_MISSION_ACCEPTED."""
        return self.result == mav.MAV_MISSION_ACCEPTED

    @property
    def timed_out(self) -> bool:
        """The vehicle stopped answering (``retries`` resends unanswered)."""
        return self.finished and self.result is None

    def deadline_s(self) -> float:
        """When (on the caller's clock) :meth:`poll` next has something to do."""
        return self._last_sent_s + self.timeout_s

    def start(self, now_s: float) -> Any:
        """The MISSION_COUNT that opens the upload (send it)."""
        msg = mav.MAVLink_mission_count_message(self.target_system, self.target_component, len(self.items),
                                                mav.MAV_MISSION_TYPE_MISSION)
        return self._sent(msg, now_s)

    def feed(self, msg: Any, now_s: float) -> Any | None:
        """Consume one received frame; returns the frame to send in answer, if any.

        Only the vehicle's MISSION_REQUEST_INT / MISSION_REQUEST (answered with the item
        asked for; a request for an item we do not have is ignored) and MISSION_ACK (ends
        the upload) of the mission type matter; every other frame is ignored.
        """
        if self.finished or msg.get_srcSystem() != self.target_system:
            return None
        if getattr(msg, "target_system", 0) not in (0, self.source[0]) or \
                getattr(msg, "target_component", 0) not in (0, self.source[1]):
            return None  # addressed to another station
        kind = msg.get_type()
        if kind not in REQUESTS and kind != "MISSION_ACK":
            return None
        if getattr(msg, "mission_type", mav.MAV_MISSION_TYPE_MISSION) != mav.MAV_MISSION_TYPE_MISSION:
            return None  # a fence or rally transfer is not ours
        if kind == "MISSION_ACK":
            self.finished, self.result = True, int(msg.type)
            return None
        seq = int(msg.seq)
        if not 0 <= seq < len(self.items):
            return None
        self.items_sent = max(self.items_sent, seq + 1)
        return self._sent(item_msg(self.items[seq], seq, self.target_system, self.target_component), now_s)

    def poll(self, now_s: float) -> Any | None:
        """Time-outs: the frame to send again when the last one went unanswered, if any.

        After ``retries`` resends without an answer the upload is :attr:`finished` (timed out).
        """
        if self.finished or now_s < self.deadline_s():
            return None
        if self.retries_used >= self.retries:
            self.finished = True
            return None
        self.retries_used += 1
        self._last_sent_s = now_s
        return self._last

    def _sent(self, msg: Any, now_s: float) -> Any:
        self._last, self._last_sent_s, self.retries_used = msg, now_s, 0
        return msg
