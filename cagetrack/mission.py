"""Mission plans the vehicle runs on its own (the MISSION mode executes them)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

from cagetrack.errors import CagetrackError, OutOfRangeError

KINDS = ("hold_depth", "track_cage", "surface")
# Bundled QGC WPL 110 mission files (package data, found in a non-editable install too).
MISSION_DIR = Path(str(files("cagetrack") / "data" / "missions"))


@dataclass(frozen=True)
class MissionItem:
    """One step of a mission.

    Attributes
    ----------
    kind : str
        ``hold_depth`` (sliding mode to ``depth_m``), ``track_cage`` (error space on the
        relayed cage depth) or ``surface``.
    duration_s : float
        How long the item lasts; ``inf`` for the last one to run until told otherwise.
    depth_m : float
        Target of ``hold_depth`` (ignored otherwise).
    """

    kind: str
    duration_s: float = math.inf
    depth_m: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise CagetrackError(f"unknown mission item kind {self.kind!r}; known: {', '.join(KINDS)}")
        if math.isnan(self.duration_s) or self.duration_s <= 0:
            raise OutOfRangeError(f"mission item duration must be positive, got {self.duration_s}")
        if not math.isfinite(self.depth_m):
            raise OutOfRangeError(f"mission item depth must be finite, got {self.depth_m}")


def thesis_mission(dive_depth_m: float = 3.0, handoff_s: float = 40.0) -> tuple[MissionItem, ...]:
    """Section V.B: depth hold to the cage mean depth, then cage tracking from ``handoff_s``."""
    return (MissionItem("hold_depth", handoff_s, dive_depth_m), MissionItem("track_cage"))


def find_mission(name_or_path: str | Path) -> Path:
    """A mission file by path, or a bundled one by name (``sea-trial``).

    Parameters
    ----------
    name_or_path : str or Path
        A path to a QGC WPL 110 file, or the stem of a bundled ``*.waypoints`` file.

    Returns
    -------
    Path
        The existing file to read; an unknown name comes back unchanged, so the reader's own
        "mission file not found" error names what the user typed.
    """
    p = Path(name_or_path)
    if p.is_file():
        return p
    bundled = MISSION_DIR / f"{name_or_path}.waypoints"
    return bundled if bundled.is_file() else p

