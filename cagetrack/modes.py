"""Mode numbers, shared by the vehicle agent and the ground station.

The numbers are MAVLink ``custom_mode`` values chosen from ArduSub's table, which pymavlink
uses to name a submarine's modes, so MAVProxy and mavutil show meaningful names:
depth hold -> ALT_HOLD (2), mission -> AUTO (3), cage tracking -> GUIDED (4, follows an
external target), surface -> SURFACE (9), manual planes -> MANUAL (19).
"""

from __future__ import annotations

import enum


class Mode(enum.IntEnum):
    """Vehicle modes; the value is the MAVLink custom_mode."""

    DEPTH_HOLD = 2
    MISSION = 3
    CAGE_TRACKING = 4
    SURFACE = 9
    MANUAL = 19

    @property
    def label(self) -> str:
        """Lower-case name for logs and CSV files, e.g. ``cage_tracking``."""
        return self.name.lower()

    @classmethod
    def parse(cls, value: str | int) -> Mode:
        """A mode from its number, name or ArduSub name; clear error otherwise."""
        if isinstance(value, int) or (isinstance(value, str) and value.isdigit()):
            try:
                return cls(int(value))
            except ValueError:
                pass
        else:
            key = value.strip().upper().replace("-", "_")
            key = ARDUSUB_ALIASES.get(key, key)
            if key in cls.__members__:
                return cls[key]
        from cagetrack.errors import CagetrackError

        known = ", ".join(f"{m.label} ({m.value})" for m in cls)
        raise CagetrackError(f"no such mode {value!r}; known: {known}")


ARDUSUB_ALIASES = {"ALT_HOLD": "DEPTH_HOLD", "AUTO": "MISSION", "GUIDED": "CAGE_TRACKING"}
