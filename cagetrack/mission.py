"""Mission plans the vehicle runs on its own (the MISSION mode executes them)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Any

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

# --- QGC WPL 110 mission files (MAVProxy ``wp save``), read and written by pymavlink's mavwp ---
# Columns: seq current frame command p1 p2 p3 p4 x y z autocontinue; a MissionItem maps onto
# one MISSION_ITEM_INT as cagetrack.messages.MISSION_CMDS says (both imported lazily: the
# vehicle's core uses MissionItem without pymavlink).

WPL_HEADER = "QGC WPL 110"


def item_msg(item: MissionItem, seq: int, target_system: int = 0, target_component: int = 0) -> Any:
    """The MISSION_ITEM_INT of ``item`` at ``seq`` (see :data:`cagetrack.messages.MISSION_CMDS`)."""
    from cagetrack import messages as mm

    return mm.mission_item_msg(target_system, target_component, seq, item.kind, item.duration_s, item.depth_m)


def item_from_msg(msg: Any) -> MissionItem:
    """The mission item of a MISSION_ITEM_INT (or MISSION_ITEM); CagetrackError if it is not one of ours."""
    from cagetrack import messages as mm

    return MissionItem(*mm.mission_item_fields(msg))


def _wp_loader() -> Any:
    from pymavlink import mavutil, mavwp

    mavutil.set_dialect("common")  # mavwp builds its items with mavutil's current dialect
    return mavwp.MAVWPLoader()


def read_wpl(path: str | Path) -> list[MissionItem]:
    """The mission items of a QGC WPL 110 file, read by pymavlink's ``mavwp.MAVWPLoader``.

    Raises
    ------
    CagetrackError
        No such file, not QGC WPL 110, a line without 12 columns or with a value that is
        not a number, a command that is not one of :data:`KINDS`, a non-finite or negative
        duration, no items at all.
    """
    p = Path(path)
    if not p.is_file():
        raise CagetrackError(f"mission file not found: {p}")
    try:
        with p.open() as fh:
            first = fh.readline().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise CagetrackError(f"cannot read mission file {p}: {exc}") from None
    if first != WPL_HEADER:
        raise CagetrackError(f"{p}: not a {WPL_HEADER} mission file (first line must be '{WPL_HEADER}', "
                             f"got {first[:40]!r})")
    loader = _wp_loader()
    try:
        loader.load(str(p))
    except UnicodeDecodeError as exc:  # a ValueError too, but not a number's fault
        raise CagetrackError(f"cannot read mission file {p}: {exc}") from None
    except ValueError as exc:
        raise CagetrackError(f"{p}: a waypoint value is not a number ({exc})") from None
    except Exception as exc:  # mavwp.MAVWPError: a line without 12 values
        raise CagetrackError(f"{p}: {exc}; expected 12 columns (seq current frame command p1 p2 p3 p4 x y z "
                             "autocontinue)") from None
    items = []
    for i in range(loader.count()):
        try:
            items.append(item_from_msg(loader.wp(i)))
        except CagetrackError as exc:
            raise CagetrackError(f"{p}: mission item {i}: {exc}") from None
    if not items:
        raise CagetrackError(f"{p}: the mission has no items")
    return items


def write_wpl(items: Sequence[MissionItem], path: str | Path) -> None:
    """Write mission items as a QGC WPL 110 file, the columns of pymavlink's ``mavwp.MAVWPLoader.save``.

    The values are written in full (Python's shortest round-trip repr), not with ``save``'s ``%f``:
    six decimals turned a duration of 1e-7 s into 0 (read back as "until told otherwise") and
    0.3 s into 0.300000 != 0.1 + 0.2, so :func:`read_wpl` gives back exactly the items written.
    """
    loader = _wp_loader()
    for seq, it in enumerate(items):
        loader.add(item_msg(it, seq))
    lines = [WPL_HEADER]
    for w in loader.wpoints:
        lines.append("\t".join([str(int(v)) for v in (w.seq, w.current, w.frame, w.command)]
                               + [repr(float(v)) for v in (w.param1, w.param2, w.param3, w.param4, w.x, w.y, w.z)]
                               + [str(int(w.autocontinue))]))
    Path(path).write_text("\n".join(lines) + "\n")
